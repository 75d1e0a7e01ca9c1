# The 10 Hz motion planner node (ros2 run flexarm_planner sac_planner --ros-args --params-file <this>).
/**:
  ros__parameters:
    planner: sac              # sac | cpt | zv | zvd (switchable at run time while no move runs)
    policy_path: ""           # "" = the shipped policy (flexarm_planner/policies/sac_policy.*)
    backend: auto             # auto (onnxruntime, else torch) | onnxruntime | torch
    params_file: ""           # arm parameters for ZV/ZVD tuning; "" = the rig (flexarm_model/config/rig.yaml)
    shaper_mode: clamped      # ZV/ZVD tuned to the clamped-tip-mass first mode (what the PDE loop rings at)
    rate_hz: 10.0             # the policy was trained at 10 Hz (paper)
    n_points: 10              # trajectory points per 0.1 s interval (plus the start point)
    stale_timeout_s: 0.5      # an input older than this holds theta_d and reports an error
    theta_dot_max_deg_s: 5.0  # paper: 5 deg/s
