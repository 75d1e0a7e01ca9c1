# Lock-step timing for the simulated rig (layered over each node's own file by
# graphs/sim_full_lockstep.yaml). The plant advances one 1 ms tick per command
# frame and publishes /clock; the controller runs one cycle per encoder sample
# on sim time. Every process and message is real: only wall-clock speed is
# taken out, so a 2-core machine that cannot hold seven 1 kHz Python processes
# in real time still runs the paper's 1 kHz loop exactly (docs/control.md, timing).
plant:
  ros__parameters:
    timing: lockstep
    lockstep_timeout: 1.0
    device_timeout: 1.0
valve_output:
  ros__parameters:
    command_timeout: 0.5        # wall clock: a scheduling stall is not a dead controller here
pde_controller:
  ros__parameters:
    use_sim_time: true
    loop_mode: sensor
    safety.joint_timeout: 0.5
    safety.tip_timeout: 0.2
    # Nominal model here: without the disturbance state the torque is clean (demo, measured:
    # peak |tau| 5000 -> 1695 N m, max dynamic tip deflection 30 -> 19 mm). Robustness runs
    # to model error keep the controller.yaml default.
    estimator.sigma_bias: 0.0
sac_planner:
  ros__parameters:
    use_sim_time: true
recorder:
  ros__parameters:
    use_sim_time: true
