# SAC training of the motion planner: the paper's Table "Parameters of the DRL
# agent" (batch 128, buffer 1e6, gamma 0.99, lr 1e-4, target smoothing 1e-3,
# 500 initial random steps, 300 steps per episode, W_e, W_thetadot, W_omegadot)
# and section IV-C (R_reach = +200, R_failure = -200, theta_dot_max = 5 deg/s,
# random angles in [0, 90] deg, +-10 % domain randomisation). What the paper
# does not give (network size, entropy coefficient, train frequency, number of
# parallel arms, the vibration reach threshold) is marked "ours"; units: angles in
# degrees (the paper's failure test reads "theta > 90"), the beam in SI; see
# docs/planner.md. Used by: flexarm train --config <this file>.
/**:
  ros__parameters:
    sac:
      learning_rate: 1.0e-4        # paper
      buffer_size: 1000000         # paper: experience buffer length 1e6
      batch_size: 128              # paper
      gamma: 0.99                  # paper: discount factor
      tau: 0.001                   # paper: target smoothing factor
      learning_starts: 500         # paper: initial random steps (transitions)
      train_freq: 1                # ours: one update round per vectorised step...
      gradient_steps: 2            # ours: ...of 2 gradient steps (n_envs=8 -> 4 transitions per update)
      ent_coef: auto               # ours: SB3 default, learned temperature (paper: beta, value not given)
      net_arch: [256, 256]         # ours: SB3 default MLP for actor and critics
      torch_threads: 1             # ours: the machine is shared
    env:
      n_modes: 3                   # paper: "considering three modes"
      plant_dt_s: 0.001            # paper: controller at 1 kHz
      planner_dt_s: 0.1            # paper: time step 0.1 s
      max_episode_steps: 300       # paper
      theta_dot_max_deg_s: 5.0     # paper
      theta_min_deg: 0.0           # paper: [0, 90] deg
      theta_max_deg: 90.0
      min_move_deg: 1.0            # ours: no zero-length moves
      w_e_per_deg: -0.005          # paper W_e; unit ours (deg)
      w_theta_dot_per_deg_s: -0.001  # paper W_thetadot; unit ours (deg/s)
      w_omega_dot_per_cm_s: -0.003 # paper W_omegadot = -0.3 per m/s (SI for the beam); dynamic tip rate
      r_reach: 200.0               # paper
      r_failure: -200.0            # paper
      reach_e_T_deg: 0.1           # paper 0.1; unit ours (deg)
      reach_theta_dot_deg_s: 0.1   # paper 0.1; unit ours (deg/s)
      reach_omega_dot_cm_s: 1.0    # ours: 1 cm/s on the dynamic rate (the paper's "0.1", read as m/s, would never bind)
      reach_tip_deflection_mm: 1.0 # ours: |omega_dyn(L)| < 1 mm too (a rate test alone passes at each turning point)
      action_hold: foh             # ours: theta_d_dot ramps between decisions (paper: not said; zoh = held)
      w_theta_d_ddot_per_deg_s2: -0.002  # ours: price of a change of command (0 = the paper's reward)
      randomise_fraction: 0.1      # paper: +-10 % on L, m, M, I_m, rhoA, EI
      controller: pde              # paper: the PDE controller inside each planner step
      params_file: ""              # "" = the rig (flexarm_model/config/rig.yaml)
    train:
      n_envs: 8                    # ours: arms stepped together in one vectorised call
      total_steps: 1500000         # paper: 5000 episodes x 300 steps (upper bound)
      checkpoint_every: 25000      # transitions between checkpoints (model + replay buffer)
      log_interval_episodes: 20    # episodes between rows of progress.csv
      seed: 0
      demonstrations: 0            # ours: transitions of a scripted smooth planner seeded into the replay buffer (0 = none, as the paper)
