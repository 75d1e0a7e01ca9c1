# sim_process with the plant in lock-step and every consumer on sim time (/clock), as
# sim_full_lockstep: the rig process (drivers + controller in one loop) runs one cycle per
# sensor frame, deterministic on a loaded machine (the tests run it).
description: sim_process in lock-step (plant /clock, rig process one cycle per sensor frame)
extends: sim_full_lockstep
nodes:
  - {name: can_sensors, enabled: false}
  - {name: tracker_bridge, enabled: false}
  - {name: valve_output, enabled: false}
  - {name: pde_controller, enabled: false}
  - name: rig_controller
    package: flexarm_control
    executable: rig_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_lockstep.yaml]
    overrides: {drivers_files: [flexarm_driver/config/driver.yaml, flexarm_bringup/config/lockstep.yaml]}
    required: true
    delay_s: 1.0
  # The planner's measured inputs come from the rig process (planner_node's single-source check).
  - name: sac_planner
    overrides:
      sources.joint_states: [rig_controller]
      sources.tip_deflection: [rig_controller]
      sources.torque_command: [rig_controller]
