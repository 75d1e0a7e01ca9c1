# Lock-step timing for the simulated rig (layered over each node's own file by
# graphs/sim_full_lockstep.yaml; the controller's and planner's are their packages'
# controller_lockstep.yaml / planner_lockstep.yaml profiles). The plant advances one 1 ms tick per command
# frame and publishes /clock; the controller runs one cycle per encoder sample
# on sim time. Every process and message is real: only wall-clock speed is
# taken out, so a 2-core machine that cannot hold seven 1 kHz Python processes
# in real time still runs the paper's 1 kHz loop exactly (docs/control.md, timing).
plant:
  ros__parameters:
    timing: lockstep
    lockstep_timeout: 1.0
    # The drive's own watchdog, here on wall time too: a tick stepped after lockstep_timeout
    # without a command finds the drive safe (locked), as the rig's valve is after 50 ms.
    device_timeout: 0.5
valve_output:
  ros__parameters:
    # Wall clock: in lock-step a scheduling stall is not a dead controller (sim time stands
    # still with it); a trip closes the valve, and its lock mid-move rings the link by
    # centimetres. 2 s: beyond the stalls of a loaded 2-core machine (0.5 s tripped mid-demo).
    command_timeout: 2.0
tracker_bridge:
  ros__parameters:
    # A line waits for theta at its stamp up to 1 s of sim time: on a loaded machine the
    # bridge's /joint_states queue runs that far behind its TCP reader, and a line given up
    # is a hole in the bag (the controller judges a tip by its stamp and predicts meanwhile).
    theta_wait: 1.0
    # Its stale and half-open (silence_timeout) judgements on sim time: a plant paused
    # for a late command sends nothing and is not silent.
    use_sim_time: true
recorder:
  ros__parameters:
    use_sim_time: true
