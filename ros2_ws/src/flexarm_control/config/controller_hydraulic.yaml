# flexarm_control in hydraulic mode (the rig's valve + cylinder), on top of controller.yaml.
# Why a lower K_d: with I_m = 30 kg m^2 the paper's K_d = 15000 puts the hub pole at
# K_d/I_m = 500 rad/s, far beyond what the valve/cylinder force loop (~60-100 rad/s)
# can realise; the loop then rings and trips (docs/control.md). K_d = 3000 (100 rad/s)
# keeps the cascade separated. K_p stays the paper's.
/**:
  ros__parameters:
    actuation: hydraulic
    K_d: 3000.0
