"""1 kHz nonlinear PDE controller, PID baseline, state estimation and actuation (force loop)."""
