# sim_full with the plant in lock-step and every consumer on sim time (/clock):
# deterministic and robust on a loaded 2-core machine. `flexarm demo` runs it.
description: sim_full in lock-step (plant /clock, controller one cycle per sample)
extends: sim_full
nodes:
  - name: plant
    parameters: [flexarm_sim/config/plant.yaml, flexarm_bringup/config/lockstep.yaml]
  - name: tracker_bridge
    parameters: [flexarm_driver/config/driver.yaml, flexarm_bringup/config/lockstep.yaml]
  - name: valve_output
    parameters: [flexarm_driver/config/driver.yaml, flexarm_bringup/config/lockstep.yaml]
  - name: pde_controller
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_lockstep.yaml]
  - name: sac_planner
    parameters: [flexarm_planner/config/planner.yaml, flexarm_planner/config/planner_lockstep.yaml]
  - name: recorder
    parameters: [flexarm_bag/config/recorder.yaml, flexarm_bringup/config/lockstep.yaml]
