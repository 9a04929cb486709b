# wlm train --config learning/configs/precision.yaml --name precision_try --processes 1 --threads 1
# An AC-PPO finetune asked for millimetres: learning/policies/finetune.yaml's recipe, continued
# from the shipped policy (default.pt: its actor, normaliser; the critics start fresh), with
# - the hand's tracking kernels sharpened on success (env.kernel_sharpening): k_pos from 200
#   up to 5000 1/m^2, k_rot from 20 up to 500 1/rad^2, x1.5 a step. reward_fraction 0.75, not
#   the paper's 0.9: over the shipped finetune the gripper term's mean sat at 0.80 of its
#   maximum (the reach after each reset and the hand's turning count in it), so 0.9 would
#   never fire; at 0.75 a steady 1.7 cm error allows k ~ 450 and any sharper kernel must be
#   earned by a tighter hand;
# - arm-target exploration 0.0075 rad (finetune.yaml 0.02): noise of a centimetre at the hand
#   hides the millimetres the sharp kernel rewards;
# - the KL anchor to the starting actor 0.01 (finetune.yaml 0.1): with a 2.7x smaller arm std
#   the same mean shift costs 7x the KL, so 0.01 is about as loose as 0.07 was before;
# - desired_kl 0.03 (finetune.yaml 0.01): for the same reason the adaptive schedule held the
#   learning rate at 1e-5 - 2e-5 with 0.01 (a first try, 90 iterations), and the actor did not move;
# - the constraint critic and P3O penalty as in finetune.yaml.
# Sized for one core of a shared 2-core machine: 360 iterations of 512 worlds x 48 steps (8.8M
# env steps). Tried once (seed 0, 34 min on one shared core): no gain over default.pt, the
# kernels stopped at k_pos 450 / k_rot 45 (docs/precision.md has the figures).
run:
  algo: acppo
  init_from: learning/policies/default.pt
  iterations: 360
  seed: 0
  checkpoint_every: 10
  update_threads: 1
  processes: 1
  init_std: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.0075, 0.0075, 0.0075, 0.0075, 0.0075, 0.0075]
env:
  n_envs: 512
  n_threads: 1
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  still_fraction: 0.1
  turn_fraction: 0.15
  target_box_scale: 1.3
  target_box_far_x: 0.55
  gripper_orientations: {nominal_fraction: 0.5, max_angle: 3.14159}
  randomization: robust
  rewards:
    lin_vel_k: 50.0
    ang_vel_k: 10.0
    gripper_pos_k: 200.0
    gripper_rot_k: 20.0
    scales: {gripper_rot_tracking: 1.0}
  kernel_sharpening:
    enabled: true
    factor: 1.5
    max_gripper_pos_k: 5000.0
    max_gripper_rot_k: 500.0
    reward_fraction: 0.75
    cooldown_updates: 10
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
  init_std: 0.05
  critic_precision: bfloat16
  max_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.015, 0.015, 0.015, 0.015, 0.015, 0.015]
ppo:
  num_steps_per_env: 48
  num_learning_epochs: 2
  num_mini_batches: 4
  learning_rate: 0.0001
  schedule: adaptive
  desired_kl: 0.03
  min_learning_rate: 0.000003
  max_learning_rate: 0.0003
  critic_learning_rate: 0.001
  use_clipped_value_loss: false
  value_bias_init: true
  entropy_coef: 0.0
  freeze_actor_iterations: 20
  update_normalizer: false
  anchor_coef: 0.01
p3o:
  form: relu
  violation_units: return
  thresholds: [0.001, 0.06, 0.1]
  kappa_start: [0.1]
  kappa_final: [0.5]
  kappa_ramp_iterations: 125
