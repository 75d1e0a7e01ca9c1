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
    parameters: [flexarm_control/config/controller.yaml]
    # lockstep.yaml's pde_controller section, for this node's name
    overrides: {use_sim_time: true, loop_mode: sensor, safety.joint_timeout: 0.5, safety.tip_timeout: 0.2,
                estimator.sigma_bias: 0.0}
    required: true
