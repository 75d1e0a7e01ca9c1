# Recorder node (flexarm_bag.recorder_node, `flexarm record`, `ros2 run flexarm_bringup recorder`).
# ROS 2 params file; override on the command line with -p name:=value.
/**:
  ros__parameters:
    # The interface table of docs/CONTRACTS.md (types: flexarm_bag.recorder_core.INTERFACE_TOPICS;
    # /torque_command is sensor_msgs/JointState, stamped). Topics outside the table are
    # subscribed once a publisher shows their type on the graph, e.g. add
    # /sim/ground_truth/... topics here to record the plant's truth.
    topics:
      - /joint_states
      - /tip_position
      - /tip_deflection
      - /target_angle
      - /desired_trajectory
      - /torque_command
      - /valve_command
      - /e_stop
      - /diagnostics
    # Bag directory to create (must not exist). "" = runs/bags/flexarm_<UTC time> under the
    # repository (git-ignored), else under the working directory.
    output: ""
    storage: mcap              # mcap | sqlite3
    compression: auto          # auto (zstd chunks for mcap, none for sqlite3) | zstd | none
    flush_period: 0.5          # s between flushes to disk: at most this much is lost to a crash
    queue_size: 200000         # writer queue [messages]; when full, messages are counted as dropped
    qos_depth: 10000           # subscription history [messages]: absorbs executor stalls of ~10 s at 1 kHz
    qos_reliability: auto      # auto (best_effort if any publisher is) | reliable | best_effort
    diagnostics_period: 1.0    # s between /diagnostics reports (immediately when a loss count grows)
    discovery_period: 0.5      # s between graph checks for topics not subscribed yet
    drain_timeout: 3.0         # s at most, after SIGINT/SIGTERM, to take what DDS already holds
    executor: events           # events (a fraction of the CPU per message) | single_threaded
