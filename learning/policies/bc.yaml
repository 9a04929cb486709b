# wlm bc --config learning/policies/bc.yaml --name ship_bc
# Cloning and DAgger in randomised worlds (sim.randomization preset `robust`): the WBC labels
# from the true state, the learner acts on the perceived (noisy, delayed) observation. Gripper
# targets come from the test box scaled by 1.3 about its centre (target_box_scale; with the test
# box itself its far low left corner was rare in the data and the clone's arm ran away there),
# its far face out to 0.55 m (target_box_far_x), where the tasks grasp; half of the fresh
# targets also turn the hand (gripper_orientations: the ranges the door, fan and baton operators
# command, at 1 rad/s). A fifth of the 80 worlds per rollout replay the task operators' command
# streams (task_streams: the approach, the reach to the grasp pose, the hand held while the base
# moves, the door's pull while backing up, the knob's twist, the baton chase) from the shipped
# library learning/policies/task_commands.npz (16 WBC episodes of each task at seed 1000, apart
# from the seeds the task figures are measured on; `python -m wlm.experiments.task_commands`
# rebuilds it, `wlm bc` harvests a missing one), so that about 64 worlds still draw as the
# paper's test does. max_angle = pi: draws are not kept short of the rotation vector's flip.
# DAgger in the task scenes as well (dagger.scenes): in every round the learner, as deployed,
# runs 10 seeded episodes of each task with its operator, and the WBC labels each step; there the
# lever, the knob and the baton push back on the hand, as nothing in the plain worlds does.
# Round i's scenes are `wlm task T --seed 2000+i`, apart from the seeds the figures use.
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
