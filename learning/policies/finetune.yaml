# wlm train --config learning/policies/finetune.yaml --name ship_acppo --init-from learning/policies/bc.pt
# AC-PPO finetune of the cloned actor on 2 CPU cores (see learning/trainer.py, finetune_config).
# 110 iterations of 128 worlds x 48 steps (676k env steps; ~2-4 min wall on 2 shared cores).
# What each setting fixes (measured; learning/policies/README.md has the figures):
# - the reward critic must fit the cloned actor's returns (~390) before the actor moves: with
#   the clipped value loss the values moved ~0.2-4 per update and after 20 critic-only updates
#   the value loss was still ~1600 (advantages = noise); value_bias_init + an unclipped value
#   loss bring it to ~90 by then and ~5 at the end.
# - a behaviour-cloning anchor (KL to the cloned actor, coef 1) keeps the actor within
#   KL ~0.01-0.02 of its start, so a noisy policy gradient cannot walk it into falls.
# - P3O violation in return units, thresholds just above the cloned actor's own levels: the
#   penalty acts on real violations only (with the N-P3O "step" reading the normalised
#   violation is ~mu/sigma, critic noise, and the penalty is active about half the time).
# - sharper tracking kernels than Table I (k = 7.5 / 1.25 / 5 give exp(-k e^2) > 0.98 at the
#   cloned actor's errors, so there is almost no gradient left to improve tracking).
run:
  algo: acppo
  iterations: 110
  seed: 0
  checkpoint_every: 10
  # exploration std in normalised action units: 0.3 Nm on the torques, 0.01 rad on the arm
  # targets (arm-target noise of 0.03 rad already made the cloned actor fall in 8% of the
  # test episodes, 0.1 rad in 92%; torque noise of 0.3 Nm cost nothing)
  init_std: [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
env:
  n_envs: 128
  vx_range: [-1.0, 1.0]   # the range the expert data covers (the paper trains on [-2, 2])
  wz_range: [-0.5, 0.5]
  rewards:                # exp(-k e^2) ~0.90-0.94 at the cloned actor's errors
    lin_vel_k: 50.0
    ang_vel_k: 10.0
    gripper_pos_k: 200.0
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
  init_std: 0.03
  max_std: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02]
ppo:
  num_steps_per_env: 48
  num_learning_epochs: 4
  num_mini_batches: 4
  # the actor's rate stays small: with std 0.01-0.03 a single Adam step at 1e-3 moved the
  # policy by KL ~300 and it fell from then on; the critics learn at their own fixed rate
  learning_rate: 0.00001
  schedule: adaptive
  desired_kl: 0.01
  min_learning_rate: 0.000001
  max_learning_rate: 0.00003
  critic_learning_rate: 0.001
  use_clipped_value_loss: false
  value_bias_init: true
  entropy_coef: 0.0
  freeze_actor_iterations: 20   # critics fit the cloned actor's returns first
  update_normalizer: false      # keep the statistics the actor was cloned under
  anchor_coef: 1.0              # KL(cloned actor || actor) on the rollout states, constant
p3o:
  form: relu
  violation_units: return
  # cloned actor in training rollouts: joint limit ~1e-5 rad, centroid ~0.045 m, contact
  # force ~0.02-0.12 N (spiky); thresholds at or just above these levels
  thresholds: [0.001, 0.06, 0.1]
  kappa_start: [0.1]
  kappa_final: [0.5]
  kappa_ramp_iterations: 90
