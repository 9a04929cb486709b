# wlm bc --config learning/configs/bc_tasks.yaml --name bc_tasks
# learning/policies/bc.yaml's recipe with task-command streams added to its data rather than
# taking its place: 80 worlds per expert and DAgger rollout instead of 64, a fifth of them
# replaying the task operators' command streams (sim.rollout.TaskStreams; the library
# runs/task_commands.npz is harvested by `wlm bc` when missing), so that about 64 still draw as
# bc.yaml does. With the budget fixed, a 20 % share traded paper-test precision for doors
# (docs/precision.md).
bc:
  epochs: 30
  batch_size: 512
  learning_rate: 0.001
  holdout_fraction: 0.1
  loss: mse
  weighting: inverse_variance
  final_std: 0.02
  seed: 0
expert:
  n_envs: 80
  steps: 1000
  episode_steps: 250
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  turn_fraction: 0.15
  randomization: robust
  target_box_scale: 1.3
  target_box_far_x: 0.55
  gripper_orientations: {nominal_fraction: 0.5, max_angle: 3.14159}
  task_streams: {path: runs/task_commands.npz, share: 0.2}
  seed: 0
dagger:
  rounds: 10
  beta0: 0.5
  beta_decay: 0.6
  epochs: 10
  rollout:
    n_envs: 80
    steps: 500
    episode_steps: 250
    vx_range: [-1.0, 1.0]
    wz_range: [-0.5, 0.5]
    turn_fraction: 0.15
    action_noise: [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
    randomization: robust
    target_box_scale: 1.3
    target_box_far_x: 0.55
    gripper_orientations: {nominal_fraction: 0.5, max_angle: 3.14159}
    task_streams: {path: runs/task_commands.npz, share: 0.2}
    seed: 1
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
