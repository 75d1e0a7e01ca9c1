# sim_full_lockstep with the paper's PID baseline in place of the PDE controller
# (the parity benchmark's PID+CPT runs).
description: sim_full_lockstep with the PID baseline controller
extends: sim_full_lockstep
nodes:
  - name: pde_controller
    enabled: false
  - name: pid_controller
    package: flexarm_control
    executable: pid_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_lockstep.yaml]
    required: true
  # The planner's /torque_command input comes from the PID controller (single-source check).
  - name: sac_planner
    overrides: {sources.torque_command: [pid_controller]}
