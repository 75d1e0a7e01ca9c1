# The rig: a 4.5 m steel link, 20 kg tip payload, hydraulic base cylinder.
# Beam and payload values are the paper's Table "Parameters"; the rest are
# ours, argued in docs/model.md. SI units throughout (the key says which).
L: 4.5            # link length [m]
rho: 7850.0       # density of the link [kg/m^3]
A: 6.84e-4        # cross-sectional area [m^2] (60x60x3 mm hollow section)
E: 2.0e+11        # Young's modulus [Pa]
I: 3.71e-7        # second moment of area [m^4]
M: 20.0           # payload mass at the tip [kg]
I_m: 30.0         # hub inertia about the joint [kg m^2] (not in the paper: see docs/model.md)
g: 9.81           # gravity, acting in the plane of motion [m/s^2]
zeta: 0.01        # structural damping ratio of each clamped mode [-] (steel link, bolted clamp)
theta_min: 0.0    # lower joint limit [rad]
theta_max: 1.5707963267948966  # upper joint limit [rad] (90 deg)
