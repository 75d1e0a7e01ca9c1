# Simulated rig: the plant emulates the hardware at the wire (socketcand CAN
# on loopback, tracker stream over TCP); the drivers are the very nodes that
# run on the rig. Start: `flexarm launch sim_rig` (ros2 launch flexarm_bringup sim_rig.launch.py).
description: simulated plant + CAN sensor, tracker and valve drivers
nodes:
  - name: plant
    package: flexarm_sim
    executable: plant
    parameters: [flexarm_sim/config/plant.yaml]
    required: true
  # Drivers connect to the plant's servers: give it a moment (drivers retry anyway).
  - name: can_sensors
    package: flexarm_driver
    executable: can_sensors
    lifecycle: true
    parameters: [flexarm_driver/config/driver.yaml]
    required: true
    delay_s: 1.0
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
