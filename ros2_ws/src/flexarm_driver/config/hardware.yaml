# The rig's hardware description: what is wired, not what is tuned. One file, read by
# the simulated plant, the three drivers and the controller's force loop (parameter
# `hardware_file`; empty means this file), and by the in-process loops
# (flexarm_driver.hardware.load_hardware). docs/wire_format.md says what each field is.
wire:
  encoder_id: 0x181
  load_cell_id: 0x182
  valve_id: 0x210
  torque_id: 0x211
  encoder_counts_per_rev: 262144    # 18-bit single-turn absolute encoder
  encoder_zero_offset: 0            # count at theta = 0 (mounting)
  velocity_lsb: 1.0e-4              # [rad/s]
  force_lsb: 0.1                    # [N]
  torque_lsb: 1.0e-3                # [N m]
linkage:
  kind: triangle                    # triangle (the rig) | constant_arm (the paper, r = 0.29 m)
  base_pivot: [0.29, -0.50]         # cylinder barrel pivot (x, z) in base_link [m]
  link_pivot: [0.24, 0.0]           # rod-eye pivot (along, normal) in the link frame [m]
  stroke_max: 0.300                 # [m]
  piston_diameter: 0.035            # [m] single-acting: force = p * pi/4 * d^2
  rod_diameter: 0.025               # [m]
  constant_arm: 0.29                # [m] constant_arm only
