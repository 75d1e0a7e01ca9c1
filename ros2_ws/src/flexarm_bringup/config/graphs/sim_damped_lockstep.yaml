# sim_full_lockstep with the damped PDE profile (partial cancellation of the root moment,
# docs/control.md): `flexarm demo --graph sim_damped_lockstep`.
description: sim_full_lockstep with the PDE law's damped profile
extends: sim_full_lockstep
nodes:
  - name: pde_controller
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_lockstep.yaml,
                 flexarm_control/config/controller_damped.yaml]
