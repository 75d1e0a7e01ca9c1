# Simulated plant (flexarm_sim plant). ROS 2 params file; every key is documented
# by its parameter descriptor (see docs/sim.md) and validated at start and at run time.
/**:
  ros__parameters:
    # Wire ids, scaling and the linkage: the hardware description the drivers load too
    # (empty: flexarm_driver/config/hardware.yaml).
    hardware_file: ""
    # The simulated tracker's pose in base_link (the tip goes out in its frame): keep equal to
    # flexarm_driver/config/driver.yaml (the bridge's calibration). Floats only.
    tracker_to_base.translation: [6.0, -2.5, 0.8]   # [m]
    tracker_to_base.rpy: [0.0, 0.0, 2.3]            # [rad] roll, pitch, yaw
    # Plant parameters: under /** too (their names are the plant's own), so that
    # `-p name:=value` and launch-file dicts override them (a node-name section
    # would win over those).
    actuator: torque          # torque (ideal, the paper's) | hydraulic
    timing: realtime          # realtime | lockstep (publishes /clock)
    rate_hz: 1000.0
    n_modes: 4
    theta0: 0.0               # start angle [rad], at rest in the gravity-deflected equilibrium
    arm_params_file: ""       # empty = flexarm_model/config/rig.yaml
    seed: 0
    device_timeout: 0.05      # drive electronics' own watchdog [s]
    lockstep_timeout: 1.0
    hold_until_first_command: true  # torque drive starts locked (static torque at theta0) until a first command
    can.host: 127.0.0.1
    can.port: 29536
    can.channel: can0
    tracker.host: 127.0.0.1
    tracker.port: 29537
    tracker.serial_link: ""   # e.g. /tmp/flexarm_tracker to also serve the serial line
    latency.encoder: 0.0003
    latency.load_cell: 0.0005
    latency.tracker: 0.001
    noise.encoder: 0.0
    noise.encoder_velocity: 0.0002
    noise.force: 5.0
    noise.tracker: 1.5e-5
    ground_truth.decimation: 1
    ground_truth.full_decimation: 10
    hydraulics.supply_pressure: 1.4e+7
    fault.encoder_dropout: false
    fault.encoder_frozen: false
    fault.load_cell_dropout: false
    fault.load_cell_frozen: false
    fault.tracker_beam_interrupt: false
    fault.tracker_dropout: false
    fault.valve_stuck: false
    fault.can_corrupt_rate: 0.0
    fault.can_loss_rate: 0.0
