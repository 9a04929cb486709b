# wlm bc --config learning/policies/bc.yaml --name ship_bc
# Cloning and DAgger in randomised worlds (sim.randomization preset `robust`): the WBC labels
# from the true state, the learner acts on the perceived (noisy, delayed) observation. Gripper
# targets come from the test box scaled by 1.3 about its centre (target_box_scale): with the
# test box itself, its far low left corner was rare in the data and the clone's arm ran away
# there (8 % falls in that corner, none with the wider box). The box's far face reaches out to
# 0.55 m (target_box_far_x), where the tasks grasp, and half of the fresh targets also turn the
# hand (gripper_orientations: sim.rollout.OrientationDraws, the ranges the door, fan and baton
# operators command, at 1 rad/s): the policy trained on the ready pose's orientation alone fell
# in 41 % of the episodes of `wlm eval --orientations -n 64`. Twice the earlier recipe's worlds per round (64):
# with 32 the clone tracked nominal speed to 0.087 m/s instead of 0.061. max_angle = pi: this
# clone was made before draws were kept short of the rotation vector's flip.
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
    seed: 1
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
