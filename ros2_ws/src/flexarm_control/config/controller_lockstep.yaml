# Profile `lockstep` (graph sim_full_lockstep): the plant advances one 1 ms tick per command
# frame and publishes /clock; the controller runs one cycle per encoder sample on sim time.
/**:
  ros__parameters:
    use_sim_time: true
    loop_mode: sensor
    # wall clock: a scheduling stall of the 2-core machine is not a dead sensor here
    safety.joint_timeout: 0.5
    safety.tip_timeout: 0.2
    # Nominal model here: without the disturbance state the torque is clean (demo, measured:
    # peak |tau| 5000 -> 1695 N m, max dynamic tip deflection 30 -> 19 mm). Robustness runs
    # to model error keep the shipped 3e4.
    estimator.sigma_bias: 0.0
