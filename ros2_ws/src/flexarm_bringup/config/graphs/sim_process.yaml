# sim_full with the drivers and the PDE controller in one process: rig_controller
# (flexarm_control/rig_node.py) reads the CAN sensors and the tracker and writes the valve in its
# own loop thread, as ros2_control's controller manager does, and publishes /joint_states,
# /tip_deflection, /tip_position and /torque_command for the planner and the recorder.
# Start: `flexarm launch sim_process`; send a target on /target_angle (std_msgs/Float64, rad).
description: plant + rig process (drivers and PDE controller in one loop) + SAC planner + recorder
extends: sim_full
nodes:
  - {name: can_sensors, enabled: false}
  - {name: tracker_bridge, enabled: false}
  - {name: valve_output, enabled: false}
  - {name: pde_controller, enabled: false}
  - name: rig_controller
    package: flexarm_control
    executable: rig_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml,
                 flexarm_control/config/controller_damped.yaml, flexarm_control/config/controller_realtime.yaml]
    # The topics' copies at 100 Hz (the loop takes every 1 kHz sample): at 1 kHz they and the
    # recorder's share of them cost the graph 0.4 of a core (docs/realtime.md, the rig process).
    # The loop's deadlines locked on to the encoder's frames: a cycle starts just after one came
    # (sample -> command latency p99 1.24 -> 0.86 ms in the rig deployment, docs/realtime.md).
    overrides: {state_decimation: 10, loop.phase_step: 1.0e-4}
    # rclpy's publish holds the GIL while Fast DDS sends; a synchronous send to a reader just
    # discovered blocked 325 ms at start-up (the whole process: the loop, the sensors stale, the
    # valve tripped). Asynchronous, a publish only queues: the command leaves on CAN, not DDS.
    env: {RMW_FASTRTPS_PUBLICATION_MODE: ASYNCHRONOUS}
    required: true
    delay_s: 1.0
  # The planner's measured inputs come from the rig process (planner_node's single-source check).
  - name: sac_planner
    overrides:
      sources.joint_states: [rig_controller]
      sources.tip_deflection: [rig_controller]
      sources.torque_command: [rig_controller]
