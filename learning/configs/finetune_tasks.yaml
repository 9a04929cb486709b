# wlm train --config learning/configs/finetune_tasks.yaml --name ft_tasks --init-from runs/bc_tasks/bc.pt
# learning/policies/finetune.yaml's AC-PPO recipe on a clone of learning/configs/bc_tasks.yaml,
# trained as the policy is deployed and where the tasks happen:
# - the hand target shifted by the integral of the hand's error (env.hand_integral, the
#   deployed `policy` controller's learning.hand_error_integral);
# - a fifth of the episodes replaying the task operators' command streams (env.task_streams);
# - hand kernels five times sharper (k = 1000 1/m^2, 100 1/rad^2): exp(-200 e^2) is still 0.98
#   at the 0.9 cm the integral leaves, exp(-1000 e^2) 0.92, so the reward still tells
#   millimetres apart;
# - one process (a second run shares the machine).
run:
  algo: acppo
  init_from: runs/bc_tasks_s0/bc.pt
  iterations: 150
  seed: 0
  checkpoint_every: 10
  update_threads: 1
  processes: 1
  init_std: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02]
env:
  n_envs: 1024
  n_threads: 1
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  still_fraction: 0.1
  turn_fraction: 0.15
  target_box_scale: 1.3
  target_box_far_x: 0.55
  gripper_orientations: {nominal_fraction: 0.5, max_angle: 3.14159}
  randomization: robust
  task_streams: {path: runs/task_commands.npz, share: 0.2}
  hand_integral: {}
  rewards:
    lin_vel_k: 50.0
    ang_vel_k: 10.0
    gripper_pos_k: 1000.0
    gripper_rot_k: 100.0
    scales: {gripper_rot_tracking: 1.0}
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
  init_std: 0.05
  critic_precision: bfloat16
  max_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.04, 0.04, 0.04, 0.04, 0.04, 0.04]
ppo:
  num_steps_per_env: 48
  num_learning_epochs: 2
  num_mini_batches: 4
  learning_rate: 0.0001
  schedule: adaptive
  desired_kl: 0.01
  min_learning_rate: 0.000003
  max_learning_rate: 0.0003
  critic_learning_rate: 0.001
  use_clipped_value_loss: false
  value_bias_init: true
  entropy_coef: 0.0
  freeze_actor_iterations: 20
  update_normalizer: false
  anchor_coef: 0.1
p3o:
  form: relu
  violation_units: return
  thresholds: [0.001, 0.06, 0.1]
  kappa_start: [0.1]
  kappa_final: [0.5]
  kappa_ramp_iterations: 125
