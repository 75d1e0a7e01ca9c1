# The real rig (no plant) with the drivers and the PDE controller in one process: rig_controller
# (flexarm_control/rig_node.py) reads the CAN bus and the tracker and writes the valve in its loop
# thread, with the drivers' settings from flexarm_driver/config/driver.yaml (parameter
# drivers_files). Set the CAN interface, the tracker address and the DDS range deliberately
# (docs/rig.md) before the first move; `rig` keeps each driver a process of its own.
description: real rig (no plant) - rig process (drivers + PDE controller in one loop), SAC planner, recorder
extends: rig
nodes:
  - {name: can_sensors, enabled: false}
  - {name: tracker_bridge, enabled: false}
  - {name: valve_output, enabled: false}
  - {name: pde_controller, enabled: false}
  - name: rig_controller
    package: flexarm_control
    executable: rig_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_damped.yaml,
                 flexarm_control/config/controller_realtime.yaml]
    # The topics' copies at 100 Hz (the loop takes every 1 kHz sample): at 1 kHz they and the
    # recorder's share of them cost the graph 0.4 of a core (docs/realtime.md, the rig process).
    # The loop's deadlines locked on to the encoder's frames: a cycle starts just after one came
    # (sample -> command latency p99 1.24 -> 0.86 ms in the rig deployment, docs/realtime.md).
    overrides: {state_decimation: 10, loop.phase_step: 1.0e-4}
    # A publish only queues (rclpy holds the GIL while Fast DDS sends; a synchronous send to a
    # reader just discovered held the whole process 325 ms): the command leaves on CAN, not DDS.
    env: {RMW_FASTRTPS_PUBLICATION_MODE: ASYNCHRONOUS}
    required: true
  # The planner's measured inputs come from the rig process (planner_node's single-source check).
  - name: sac_planner
    overrides:
      sources.joint_states: [rig_controller]
      sources.tip_deflection: [rig_controller]
      sources.torque_command: [rig_controller]
