# wlm train --config learning/configs/scratch.yaml --name scratch
# AC-PPO from random weights with the reward-aware curriculum and the Table I reward terms, on
# nominal worlds (no cloning phase), 256 worlds x 24 steps per iteration (6144 env steps).
# Measured here (experiments/results/scratch/README.md): 1850 iterations (11.4M env steps) in
# 59 minutes with a second run beside it on the 2 cores; the policy passes the paper's test
# (0 falls in 384 episodes, vx RMSE 0.068 m/s, gripper median 3.8 cm). Alone on both cores
# (n_threads: null, update_threads: 0) the same 1850 iterations took 22 minutes and passed too
# (vx RMSE 0.089 m/s, gripper 3.2 cm): `wlm train --config learning/configs/scratch.yaml
# --name scratch --threads 0`.
# Choices that differ from the finetune recipe, and why:
# - arm targets around the ready pose (action.arm_reference: ready): from random weights a zero
#   action then holds a sensible arm; around the measured arm the 0.3 rad exploration noise
#   random-walks it (pilot, 100 iterations: the box curriculum never widened);
# - kernels sharper than Table I's widths (lin_vel_k 7.5, ang_vel_k 1.25, gripper_pos_k 5):
#   with those, exp(-5 e^2) is 0.99 at 5 cm and the gripper stalled at 7.2 cm (table1/ run);
# - one MuJoCo and one torch thread: two runs shared the two cores (a lone run may take
#   every core with `--threads 0`; torch's two-threaded update rounds differently, so the run
#   takes another path from the same seed).
run:
  algo: acppo
  iterations: 1850
  seed: 0
  checkpoint_every: 50
  keep_checkpoints: 5
  init_std: null
  update_threads: 1
env:
  n_envs: 256
  n_threads: 1
  still_fraction: 0.1
  turn_fraction: 0.15
  action:
    arm_reference: ready
  vx_range: [-1.0, 1.0]
  wz_range: [-0.5, 0.5]
  rewards:
    lin_vel_k: 20.0
    ang_vel_k: 4.0
    gripper_pos_k: 30.0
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
