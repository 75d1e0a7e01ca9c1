"""ROS-free beam model of the flexible manipulator: clamped-tip-mass modes, assumed-mode dynamics, static equilibrium, fixed-step and batched integrators, hydraulics, metrics."""
