# flexarm_control: 1 kHz controller (pde_controller / pid_controller).
# ROS 2 parameter file. Every value is validated at start-up and on every change
# (refused with the reason, never clamped). Units in the names / comments.
/**:
  ros__parameters:
    # law: pde | pid is preset by the executable (pde_controller / pid_controller); not set here
    actuation: torque             # torque: ideal-torque plant | hydraulic: valve via the force loop
    estimator: observer           # observer (modal Kalman filter) | tip_mode (static + first mode)
    estimator.sigma_bias: 30000.0 # N m/sqrt(s): disturbance state; robust to +-40 % model error, noisier torque
    root_moment_content: hub_reaction
    loop_mode: thread             # thread (perf_counter deadlines) | timer (rclpy) | sensor (per sample)
    rate_hz: 1000.0
    arm_params_file: ""           # "" = the rig (flexarm_model/config/rig.yaml)
    n_modes: 4
    linkage_kind: triangle        # triangle (rig) | constant_arm (paper, r = 0.29 m)
    # PDE law. Paper: K_p = 12000 N m/rad, K_d = 15000 N m s/rad (the node's built-in
    # defaults). alpha weighs the Lyapunov function only. Checked against Lemmas 1-2,
    # V_dot < 0 and the sampled loop with `delay_steps` cycles of sensor-to-actuator
    # delay. Over DDS + CAN to the drive the delay is 2-4 ms (docs/control.md); with
    # I_m = 30 kg m^2 the paper's K_d puts the hub pole at K_d/I_m = 500 rad/s and the
    # sampled loop is unstable from 3 cycles of delay (refused: it needs I_m >= 50).
    # K_d = 3000 (100 rad/s) is stable to beyond 5 cycles and tracks better (slow
    # pole K_p/K_d = 4 1/s instead of 0.8).
    K_p: 12000.0
    K_d: 3000.0
    alpha: 0.5
    delay_steps: 3
    max_fast_pole_radius: 0.9
    # PID baseline (paper: 150000, 100000, 20000)
    pid.K_p: 150000.0
    pid.K_i: 100000.0
    pid.K_d: 20000.0
    use_estimated_theta_dot: false      # K_d on the encoder's rate (model-free)
    safety.joint_timeout: 0.05          # s (gap -> valve closed; re-arms on fresh data)
    safety.tip_timeout: 0.02            # s -> beam lost, estimator predicts
    safety.tip_loss_limit: 0.0          # s, 0 = beam loss never faults
    safety.theta_min_deg: 0.0
    safety.theta_max_deg: 90.0
    safety.theta_margin_deg: 2.0
    safety.tracking_error_limit_deg: 5.0
    safety.tau_limit: 5000.0            # N m
    safety.safe_torque: hold            # ideal-torque safe state: hold | zero
    force_loop.k_p: 2.0e-4              # 1/N
    force_loop.k_i: 2.0e-3              # 1/(N s)
    force_loop.k_v: 3.4                 # s/m
    force_loop.force_min: 0.0           # N (push only)
    force_loop.force_max: 12000.0       # N
    force_loop.rate_limit: 200.0        # 1/s
    interp.blend_time: 0.05             # s: a plan velocity step is spread over this
    interp.stop_time: 0.5               # s
    diagnostics_period: 1.0             # s
    timing_report: ""
