# wlm train --config learning/policies/finetune.yaml --name ship_acppo --threads 1 --processes 1
# This recipe (measured in learning/policies/README.md) adds to the one described below:
# - the hand target shifted by the integral of the hand's error (env.hand_integral), as the
#   deployed `policy` controller does (learning.hand_error_integral): trained as deployed;
# - a fifth of the episodes replaying the task operators' command streams (env.task_streams);
# - hand kernels five times sharper (k = 1000 1/m^2, 100 1/rad^2): exp(-200 e^2) is still 0.98
#   at the 0.9 cm the integral leaves, exp(-1000 e^2) 0.92;
# - default.pt itself was trained with `--processes 1 --threads 1` (937 s on a shared 2-core
#   machine), beside a second run.
# AC-PPO finetune of the actor cloned under randomisation (bc.yaml, `init_from` below), in
# randomised worlds (sim.randomization preset `robust`, full level: the clone has seen the whole
# range). 150 iterations of 1024 worlds x 48 steps (7.4M env steps).
# What each setting is for (measured; learning/policies/README.md has the figures):
# - the reward critic fits the cloned actor's returns before the actor moves: value_bias_init,
#   an unclipped value loss and 20 critic-only iterations (with the clipped loss the values moved
#   ~0.2-4 per update and the first policy gradients followed noise);
# - exploration 0.5 Nm on the torques, 0.02 rad on the arm targets (arm-target noise of 0.03 rad
#   made the earlier nominal clone fall in 8 % of the test episodes), capped at twice that;
# - actor learning rate 1e-4 under an adaptive KL schedule (ceiling 3e-4) and a KL anchor to the
#   clone of 0.1: looser than the nominal recipe (3e-5, anchor 1), which left the actor where
#   it started;
# - P3O violation in return units with thresholds just above the clone's own cost levels, so
#   the penalty acts on real violations only;
# - gripper targets and orientations drawn as in bc.yaml (the box scaled by 1.3, reaching out to
#   0.55 m; half the episodes turn the hand), and a reward for the hand's orientation beyond
#   Table I (gripper_rot_tracking, k = 20: exp(-20 theta^2) is 0.82 at the clone's 0.1 rad under
#   turning commands); it left the clone's orientation error where it was (0.098 rad against
#   0.097 in `wlm experiment orientations`); one MuJoCo and one torch
#   thread (with every core for the update, torch's threads stall whenever another process
#   shares the cores);
# - sharper tracking kernels than Table I (k = 7.5 / 1.25 / 5 give exp(-k e^2) > 0.98 at the
#   clone's errors: no gradient left to improve tracking);
# - 1024 worlds a rollout and 2 epochs of 4 minibatches (12288 samples each): the update costs
#   half as much per sample as 4 epochs, and with eight times the data per update it tracked as
#   well as 128 worlds x 4 epochs (which 2 epochs at 128 worlds did not: docs/design.md); the
#   env's per-step Python and the actor's inference spread over twice the worlds of 512;
# - the critics in bfloat16 (network.critic_precision): their matrix products 2.7x faster, their
#   values within 1 % of an advantage's spread of float32 critics; the actor stays float32;
# - two data-parallel processes of 512 worlds (run.processes; one MuJoCo and one torch thread
#   each): the env's Python and the inference of one run beside the other's instead of leaving
#   a core idle (448 s against 485 s in one process, on an idle machine).
run:
  algo: acppo
  init_from: learning/policies/bc.pt
  iterations: 150
  seed: 0
  checkpoint_every: 10
  update_threads: 1
  processes: 2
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
  task_streams: {path: learning/policies/task_commands.npz, share: 0.2}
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
