# SAC training of the shipped planner (ours, docs/planner.md "The residual task"): the policy
# adds a bounded residual rate to the ZVD-shaped CPT and is trained on the loop that is deployed
# in the graph as closely as the batched loop allows: the damped PDE law with the shipped gains
# (controller profiles lockstep + damped), the simulator's sensor noise times a random factor,
# the tip rate fitted as the planner node fits it, up to 3 ms of decision latency, moves of
# 2-90 deg, +-10 % randomisation of L, M, I_m, rhoA, EI. The paper's task: sac_paper.yaml.
# Used by: flexarm train --config <this file>.
/**:
  ros__parameters:
    sac:
      learning_rate: 3.0e-4        # ours (paper 1e-4): a budget of ~150k gradient steps
      buffer_size: 1000000         # paper
      batch_size: 256              # ours (paper 128)
      gamma: 0.99                  # paper
      tau: 0.005                   # ours (paper 1e-3)
      learning_starts: 500         # paper
      train_freq: 1                # ours: one update round per vectorised step...
      gradient_steps: 4            # ours: ...of 4 gradient steps (16 arms -> 4 transitions per update)
      ent_coef: auto_0.05          # ours: learned, from a small start (the residual's noise is the ring)
      target_entropy: -3.0         # ours
      net_arch: [128, 128]         # ours
      torch_threads: 1             # ours: the machine is shared
    env:
      task: residual_zvd
      residual_scale_deg_s: 1.0
      controller: pde_damped
      controller_profile: lockstep
      sensor_noise_max: 2.0
      latency_max_samples: 3
      min_move_deg: 2.0
      max_episode_steps: 350
      # ours: the reference already heads for the target, so the reward prices vibration, not
      # progress: W_omega_dot 100x the paper's, W_e 1/10 (it still pulls the offset back to the
      # target once the reference has ended). With the paper's balance (W_e -5e-3, W_omega_dot
      # -0.03) the policy learnt to run ahead of the reference and rang more (docs/planner.md).
      w_omega_dot_per_cm_s: -0.3
      w_e_per_deg: -5.0e-4
      w_residual_per_deg_s: -0.05  # ours: a price on the residual itself (it leaves ZVD alone where it cannot do better)
    train:
      n_envs: 16
      total_steps: 1000000
      checkpoint_every: 25000
      log_interval_episodes: 20
      seed: 0
      demonstrations: 20000        # ours: transitions of the reference itself (a zero residual)
