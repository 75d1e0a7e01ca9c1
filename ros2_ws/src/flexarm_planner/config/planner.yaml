# The 10 Hz motion planner node (ros2 run flexarm_planner sac_planner --ros-args --params-file <this>),
# the file every graph passes. The shipped defaults (planner sac, 10 Hz, 10 points per interval,
# 0.5 s stale timeout, 5 deg/s) live in flexarm_planner/config.py PlannerConfig, and the node's
# parameters (names, ranges, descriptions) are derived from it. This file holds only the rig's
# deviations (none today); profiles planner_<name>.yaml are layered after it. A key that
# repeats its default fails tests/test_config_files.py.
/**:
  ros__parameters: {}
