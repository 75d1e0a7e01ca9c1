# Simulated rig + the 1 kHz PDE controller (paper eqs. 17-18; on this wall-clock graph with the
# damped and realtime profiles: docs/results/loop_timing.md). Without a planner the controller
# holds its start angle until a /desired_trajectory arrives.
description: sim_rig + PDE controller
extends: sim_rig
nodes:
  - name: pde_controller
    package: flexarm_control
    executable: pde_controller
    lifecycle: true
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_damped.yaml,
                 flexarm_control/config/controller_realtime.yaml]
    required: true
