# wlm bc --config learning/policies/bc.yaml --name ship_bc   (the shipped policy's first phase)
bc:
  epochs: 30
  batch_size: 512
  learning_rate: 0.001
  holdout_fraction: 0.1
  loss: mse
  weighting: inverse_variance
  final_std: 0.02
  seed: 0
expert:            # expert-only data flown with the WBC (used when no --data is given)
  n_envs: 32
  steps: 1000
  episode_steps: 250
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  seed: 0
dagger:
  rounds: 8
  beta0: 0.5
  beta_decay: 0.5
  epochs: 10
  rollout:
    n_envs: 32
    steps: 250
    episode_steps: 250
    vx_range: [-1.0, 1.0]
    wz_range: [-0.5, 0.5]
    # DART-style noise on the executed action (normalised units): torques 0.03 (0.3 Nm),
    # arm targets 0.01 rad; labels stay clean
    action_noise: [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
    seed: 1
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
