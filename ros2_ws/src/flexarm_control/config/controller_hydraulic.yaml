# Profile `hydraulic`: the rig's valve + cylinder through the linkage; load after
# controller.yaml. The force loop (force_loop.*) turns the PDE torque into a
# spool command on the load-cell force; the shipped K_d = 3000 keeps the hub
# pole (100 rad/s) below the force loop's bandwidth, which the paper's K_d = 15000
# (500 rad/s) is not (docs/control.md).
/**:
  ros__parameters:
    actuation: hydraulic
    # The disturbance state at 3e4 N m/sqrt(s) puts ~250 N m of sample-to-sample noise
    # into the torque demand, which the force loop turns into spool chatter and a
    # 0.2 deg RMSE (in-process, 10 s CPT moves); 3e3 gives 0.011 deg.
    estimator.sigma_bias: 3000.0
