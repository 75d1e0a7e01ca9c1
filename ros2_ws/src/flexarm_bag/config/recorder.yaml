# Recorder node (flexarm_bag.recorder_node, `flexarm record`, `ros2 run flexarm_bringup recorder`).
# ROS 2 params file; override on the command line with -p name:=value.
# Only what a user is meant to edit is here: every other parameter keeps its default from
# flexarm_bag.recorder_core.RecorderConfig (the table in docs/analysis.md): output, storage,
# compression, flush_period, queue_size, qos_depth, qos_reliability, diagnostics_period,
# discovery_period, drain_timeout, executor. A key that repeats its default fails
# flexarm_bag/test/test_config.py.
/**:
  ros__parameters:
    # The interface table of docs/CONTRACTS.md (types: flexarm_bag.recorder_core.INTERFACE_TOPICS;
    # /torque_command is sensor_msgs/JointState, stamped), listed so that it can be edited here:
    # topics outside the table are subscribed once a publisher shows their type on the graph,
    # e.g. add /sim/ground_truth/... topics here to record the plant's truth.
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
