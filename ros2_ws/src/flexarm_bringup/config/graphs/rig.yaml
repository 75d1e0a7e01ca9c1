# On the rig: drivers on the real CAN bus and tracker, PDE controller, SAC
# planner, recorder; no simulated plant. Set the CAN interface, the tracker
# address and the DDS range deliberately (docs/rig.md) before the first move.
description: real rig (no plant) - drivers, PDE controller, SAC planner, recorder
nodes:
  - name: can_sensors
    package: flexarm_driver
    executable: can_sensors
    lifecycle: true
    parameters: [flexarm_driver/config/driver.yaml]
    required: true
  - name: tracker_bridge
    package: flexarm_driver
    executable: tracker_bridge
    lifecycle: true
    parameters: [flexarm_driver/config/driver.yaml]
    required: true
  - name: valve_output
    package: flexarm_driver
    executable: valve_output
    lifecycle: true
    parameters: [flexarm_driver/config/driver.yaml]
    required: true
  - name: pde_controller
    package: flexarm_control
    executable: pde_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_damped.yaml,
                 flexarm_control/config/controller_realtime.yaml]
    required: true
  - name: sac_planner
    package: flexarm_planner
    executable: sac_planner
    parameters: [flexarm_planner/config/planner.yaml]
    required: true
  - name: recorder
    package: flexarm_bag
    executable: recorder
    parameters: [flexarm_bag/config/recorder.yaml]
    required: false
