# wlm train --config learning/configs/scratch.yaml --name scratch
# AC-PPO from random weights with the reward-aware curriculum and Table I rewards, on nominal
# worlds (no cloning phase). 256 worlds x 24 steps per iteration (6144 env steps).
run:
  algo: acppo
  iterations: 2000
  seed: 0
  checkpoint_every: 20
  init_std: null
env:
  n_envs: 256
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
network:
  actor_hidden: [256, 128, 64]
  critic_hidden: [256, 128, 64]
  # normalised action units: 3 Nm on the torques, 0.3 rad on the arm targets at the start
  init_std: [0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
ppo:
  num_steps_per_env: 24
  num_learning_epochs: 5
  num_mini_batches: 4
  learning_rate: 0.0005
  schedule: adaptive
  desired_kl: 0.01
  entropy_coef: 0.003
p3o:
  form: relu
  violation_units: return
  thresholds: [0.001, 0.06, 0.1]
  kappa_start: [0.1]
  kappa_final: [0.5]
  kappa_ramp_iterations: 500
