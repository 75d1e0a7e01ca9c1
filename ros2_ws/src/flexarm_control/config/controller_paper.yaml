# Profile `paper`: the paper's printed PDE gains (section IV: K_p = 12000, K_d = 15000), for
# reproducing its tables; never the default. The shipped K_d = 3000 with delay_steps 3 is what
# the ROS graph runs: at its measured loop delay the paper's K_d (hub pole K_d/I_m = 500 rad/s)
# is unstable at I_m = 30 kg m^2 (docs/control.md). The paper's ideal sensing is a property of
# the plant/loop (the in-process loop's sensor model), not of the controller.
/**:
  ros__parameters:
    K_d: 15000.0
    delay_steps: 1     # the paper's gains pass the sampled-loop check only with <= 1 cycle of delay
