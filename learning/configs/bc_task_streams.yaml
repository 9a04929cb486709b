# wlm bc --config learning/configs/bc_task_streams.yaml --name bc_streams --dagger 4
# learning/policies/bc.yaml's recipe with 40 % of the expert and DAgger episodes replaying the
# task operators' command streams (sim.rollout.TaskStreams): the approach, the reach to the
# grasp pose, the hand held while the base moves, the door's pull while backing up, the knob's
# twist, the baton chase, in plain randomised worlds. The library (runs/task_commands.npz, 16
# WBC episodes of each of door, door_push, fan, baton, seed 1000: apart from the seeds the
# task figures are measured on) is harvested by `wlm bc` when missing (about 2 minutes);
# `python -m wlm.experiments.task_commands` builds it explicitly. The other 60 % draw as bc.yaml.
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
  n_envs: 64
  steps: 1000
  episode_steps: 250
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  turn_fraction: 0.15
  randomization: robust
  target_box_scale: 1.3
  target_box_far_x: 0.55
  gripper_orientations: {nominal_fraction: 0.5, max_angle: 3.14159}
  task_streams: {path: runs/task_commands.npz, share: 0.4}
  seed: 0
dagger:
  rounds: 10
  beta0: 0.5
  beta_decay: 0.6
  epochs: 10
  rollout:
    n_envs: 64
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
    task_streams: {path: runs/task_commands.npz, share: 0.4}
    seed: 1
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
