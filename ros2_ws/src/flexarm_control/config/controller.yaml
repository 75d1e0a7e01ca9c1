# flexarm_control: 1 kHz controller (pde_controller / pid_controller), the file every graph passes.
# The shipped defaults live in the config dataclasses (flexarm_control/core.py ControllerConfig,
# laws.PDEGains, safety.SafetyLimits, actuation.ForceLoopConfig; node-only settings in
# flexarm_control/config.py ControllerNodeConfig), and the node's parameters (names, ranges,
# descriptions) are derived from them: `ros2 param describe /pde_controller K_d`.
# This file holds only the rig's deviations from them (none today); profiles
# controller_<paper|hydraulic|lockstep>.yaml are layered after it. A key that repeats its
# default fails tests/test_config_files.py. Every value is validated at start-up and on every
# change (refused with the reason, never clamped).
/**:
  ros__parameters: {}
