# Simulated rig + the 1 kHz PDE controller (paper eqs. 17-18). Without a
# planner the controller holds its start angle until a /desired_trajectory arrives.
description: sim_rig + PDE controller
extends: sim_rig
nodes:
  - name: pde_controller
    package: flexarm_control
    executable: pde_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml]
    required: true
