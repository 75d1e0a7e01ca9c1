# The paper's PID baseline in place of the PDE controller.
description: sim_rig + PID baseline controller (paper's comparison)
extends: sim_control
nodes:
  - name: pde_controller
    enabled: false
  - name: pid_controller
    package: flexarm_control
    executable: pid_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_realtime.yaml]
    required: true
