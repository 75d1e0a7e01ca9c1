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
    # env: the defaults of flexarm_planner.env.EnvConfig are the paper's table (n_modes 3, 1 kHz plant,
    # 0.1 s steps, 300 steps, 5 deg/s, [0, 90] deg, W_e -5e-3/deg, W_thetadot -1e-3/(deg/s),
    # W_omegadot -0.3/(m/s), R_reach +200, R_failure -200, reach 0.1 deg and 0.1 deg/s, +-10 %
    # randomisation, PDE controller) plus ours (foh hold, W_thetaddot_d, 1 cm/s and 1 mm reach band;
    # docs/planner.md, "Training environment"). List only deviations here; a run records the whole env.
    env:
      controller_profile: paper    # the paper's printed gains (K_d 15000); default: lockstep, the shipped gains
    train:
      n_envs: 8                    # ours: arms stepped together in one vectorised call
      total_steps: 1500000         # paper: 5000 episodes x 300 steps (upper bound)
      checkpoint_every: 25000      # transitions between checkpoints (model + replay buffer)
      log_interval_episodes: 20    # episodes between rows of progress.csv
      seed: 0
      demonstrations: 0            # ours: transitions of a scripted smooth planner seeded into the replay buffer (0 = none, as the paper)
