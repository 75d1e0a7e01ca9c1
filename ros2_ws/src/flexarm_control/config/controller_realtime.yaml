# Profile `realtime`: what the graphs that run on a wall clock (sim_control, sim_full, sim_pid,
# rig) add to the shipped values, for the sample timing they have: joint samples ~2 ms old, a
# quarter of the cycles without a new one, the command a cycle late (docs/realtime.md).
# Measured by `python benchmarks/bench_loop_timing.py` (docs/results/loop_timing.md), on the
# deployed loop with that timing, from rest at 0 deg, plants nominal and +-20 %:
# - the observer's disturbance state (3e4 N m/sqrt(s)) turns the stamp gaps into torque: the
#   arm dives to its end stop within 0.1-0.7 s of arming (as the graph did); without it, and
#   with the damped law (layered before this file: partial cancellation and the integral take
#   the model error instead), every case stays armed;
# - the paper's PID gains (K_d 20000) are unstable with these delays: K_d 8000 holds.
/**:
  ros__parameters:
    estimator.sigma_bias: 0.0
    pid.K_d: 8000.0
