# Profile `damped`: the PDE law with partial cancellation of the root moment (docs/control.md,
# "A law that damps the link"). H cancels the static root moment at the measured angle and
# half of the rest; the other half acts on the hub, whose K_d then takes energy out of the
# link (a collocated, passive coupling), so a ring decays in about a second instead of tens of
# seconds, and a model error no longer turns the cancellation into positive feedback. The
# rigid inertia the uncancelled part leaves on the hub is fed forward on theta_d_ddot; the
# integral removes the steady error a wrong static model leaves (no disturbance state needed).
/**:
  ros__parameters:
    pde.cancel_fraction: 0.5
    pde.K_i: 6000.0
    # The bound of the loop-timing safe state (thread and timer loops): this law, with profile
    # realtime's estimator, held with 55 % of its cycles late and 45 % without a new sample
    # (benchmarks/bench_loop_timing.py, sim_full+late55; the PID of profile realtime did not).
    loop.max_late_fraction: 0.5
