# Drivers of the rig (flexarm_driver can_sensors, tracker_bridge, valve_output).
# ROS 2 params file. In the simulator the bus is python-can's socketcand client on
# the plant's loopback server; on the rig set can.interface: socketcan, can.channel: can0.
/**:
  ros__parameters:
    can.interface: socketcand
    can.channel: can0
    can.host: 127.0.0.1
    can.port: 29536
    # CAN ids, scaling and the linkage: the hardware description, parameter hardware_file
    # (empty: flexarm_driver/config/hardware.yaml).
    # Where the laser tracker stands in base_link (tracker_bridge converts each line with it;
    # docs/wire_format.md): keep equal to the plant's (flexarm_sim/config/plant.yaml), the
    # simulated tracker's true pose. Not identity on purpose: every graph run exercises the
    # transform. p_base = Rz(yaw) Ry(pitch) Rx(roll) p_tracker + translation. Floats only.
    tracker_to_base.translation: [6.0, -2.5, 0.8]   # [m]
    tracker_to_base.rpy: [0.0, 0.0, 2.3]            # [rad] roll, pitch, yaw
    # Names used by one node only live here too, so `-p` / launch dicts override them;
    # the node sections below hold the names two nodes use with different meanings.
    joint_name: theta                 # can_sensors (/joint_states), valve_output (/torque_command)
    load_cell_stale_timeout: 0.010    # can_sensors
    frozen_frames: 5                  # can_sensors
    mode: torque              # valve_output: torque | hydraulic, must match the plant's actuator
    command_timeout: 0.020    # valve_output
    watchdog_period: 0.002    # valve_output
    max_torque: 5000.0        # valve_output
    transport: tcp            # tracker_bridge: tcp | serial
    tcp.host: 127.0.0.1
    tcp.port: 29537
    serial.device: /tmp/flexarm_tracker
    serial.baud: 921600
    link_length: 4.5
    along_tolerance: 0.10
    theta_max_age: 0.0015
    theta_max_gap: 0.0015     # interpolate theta only between adjacent 1 kHz samples [s]
    theta_wait: 0.100
    rate_filter_hz: 0.0       # > 0 publishes a filtered omega_dot(L)

can_sensors:
  ros__parameters:
    stale_timeout: 0.010
    stamp_source: frame

tracker_bridge:
  ros__parameters:
    stale_timeout: 0.05
    stamp_source: line
