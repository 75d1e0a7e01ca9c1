# sim_full on the hydraulic plant: servo valve, single-acting cylinder through
# the linkage, push-only force; the controller's force loop turns its torque
# into a spool command (flexarm_control/config/controller_hydraulic.yaml).
description: sim_full with the hydraulic plant, valve driver and force loop
extends: sim_full
nodes:
  - name: plant
    overrides: {actuator: hydraulic}
  - name: valve_output
    overrides: {mode: hydraulic}
  - name: pde_controller
    parameters: [flexarm_control/config/controller.yaml, flexarm_control/config/controller_hydraulic.yaml]
