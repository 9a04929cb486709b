# wlm bc --config learning/configs/bc_scenes.yaml --name bc_scenes
# learning/policies/bc.yaml with DAgger in the task scenes as well (dagger.scenes): in every
# round the learner, as deployed, runs 10 seeded episodes of each task with its operator, and
# the WBC labels each step. The cloning rollouts' plain worlds replay the operators' commands but
# hold no lever, knob or baton; here the part pushes back on the hand. Round i's scenes are
# `wlm task T --seed 2000+i`, apart from the seeds the task figures are measured on.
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
  task_streams: {path: learning/policies/task_commands.npz, share: 0.2}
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
    task_streams: {path: learning/policies/task_commands.npz, share: 0.2}
    seed: 1
  scenes:
    tasks: [door, door_push, fan, baton]
    episodes_per_task: 10
    seed: 2000
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
