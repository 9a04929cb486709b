# wlm train --config learning/policies/finetune.yaml --name ship_acppo --init-from runs/ship_bc/bc.pt
# AC-PPO finetune of the cloned actor on 2 CPU cores (see learning/trainer.py, finetune_config).
run:
  algo: acppo
  iterations: 30
  seed: 0
  checkpoint_every: 10
  # exploration std in normalised action units: 0.3 Nm on the torques, 0.01 rad on the arm
  # targets (arm-target noise of 0.03 rad already made the cloned actor fall in 8% of the
  # test episodes, 0.1 rad in 92%; torque noise of 0.3 Nm cost nothing)
  init_std: [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
env:
  n_envs: 64
  vx_range: [-1.0, 1.0]   # the range the expert data covers (the paper trains on [-2, 2])
  wz_range: [-0.5, 0.5]
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
  init_std: 0.03
  max_std: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02]
ppo:
  num_steps_per_env: 24
  num_learning_epochs: 4
  num_mini_batches: 4
  # the actor's rate starts tiny: with std 0.01-0.03 a single Adam step at 1e-3 moved the
  # policy by KL ~300 and it fell from then on; the critics learn at their own fixed rate
  learning_rate: 0.00001
  schedule: adaptive
  desired_kl: 0.005
  min_learning_rate: 0.000001
  max_learning_rate: 0.00001
  critic_learning_rate: 0.001
  entropy_coef: 0.0
  freeze_actor_iterations: 20   # critics fit the cloned actor's returns first
  update_normalizer: false      # keep the statistics the actor was cloned under
p3o:
  form: relu
  thresholds: [0.0, 0.2, 1.0]
  kappa_start: [0.1]
  kappa_final: [1.0]
  kappa_ramp_iterations: 100
