# wlm train --config learning/policies/finetune_robust.yaml --name robust_acppo --init-from runs/robust_bc/bc.pt
# AC-PPO finetune of the actor cloned under randomisation (bc_robust.yaml), in randomised worlds
# (sim.randomization preset `robust`, full level: the clone has seen the whole range).
# Same critic-first start, P3O in return units and sharper kernels as finetune.yaml; exploration
# and the anchor to the clone are looser.
run:
  algo: acppo
  iterations: 150
  seed: 0
  checkpoint_every: 10
  init_std: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02]
env:
  n_envs: 128
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  randomization: robust
  rewards:
    lin_vel_k: 50.0
    ang_vel_k: 10.0
    gripper_pos_k: 200.0
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
  init_std: 0.05
  max_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.04, 0.04, 0.04, 0.04, 0.04, 0.04]
ppo:
  num_steps_per_env: 48
  num_learning_epochs: 4
  num_mini_batches: 4
  learning_rate: 0.00003
  schedule: adaptive
  desired_kl: 0.01
  min_learning_rate: 0.000003
  max_learning_rate: 0.0001
  critic_learning_rate: 0.001
  use_clipped_value_loss: false
  value_bias_init: true
  entropy_coef: 0.0
  freeze_actor_iterations: 20
  update_normalizer: false
  anchor_coef: 0.3
p3o:
  form: relu
  violation_units: return
  thresholds: [0.001, 0.06, 0.1]
  kappa_start: [0.1]
  kappa_final: [0.5]
  kappa_ramp_iterations: 120
