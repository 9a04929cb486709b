"""AC-PPO through the runner on the real loco-manipulation env: a smoke test of the plumbing
(OBS_DIM-d obs, 12-d action, 3 costs, time-outs with final_obs, curriculum, checkpoint, export)."""

import math

import torch

import wlm.learning.env as env_mod
from wlm.learning.checkpoint import export_policy, load_checkpoint, save_checkpoint
from wlm.learning.networks import NetworkConfig
from wlm.learning.p3o import P3OConfig, make_acppo
from wlm.learning.ppo import PPOConfig
from wlm.learning.rewards import COST_NAMES
from wlm.learning.runner import RolloutRunner
from wlm.sim.layout import OBS_DIM


def test_two_acppo_iterations_on_the_env(tmp_path):
    env = env_mod.LocoManipEnv(env_mod.EnvConfig(n_envs=4, n_threads=1, episode_length_s=0.1))
    try:
        torch.manual_seed(0)
        net = NetworkConfig(actor_hidden=(32,), critic_hidden=(32,), init_std=0.3, max_std=0.5)
        alg = make_acppo(OBS_DIM, 12, env.num_envs, net,
                         PPOConfig(num_steps_per_env=8, num_mini_batches=2,
                                   num_learning_epochs=2), P3OConfig())
        runner = RolloutRunner(env, alg, curriculum=env.curriculum)
        hist = runner.learn(2)
        last = hist[-1]
        assert alg.iteration == 2 and alg.storage.K == len(COST_NAMES)
        st = alg.storage  # still holds the last rollout (clear() only rewinds)
        assert st.truncated.any()  # 0.1 s episodes time out every 5 steps, bootstrapped:
        assert (st.bootstrap_values[st.truncated] != 0).all()
        assert (st.bootstrap_values[~st.truncated] == 0).all()
        assert last["episode/length"] <= 5
        for key in ("loss/value", "loss/cost_value", "reward/gripper_pos_tracking",
                    "constraint/arm_centroid_distance/violation", "curriculum/level"):
            assert key in last and math.isfinite(last[key]), key
        path = save_checkpoint(tmp_path / "ck.pt", alg, curriculum=env.curriculum)
        info = load_checkpoint(path, alg, curriculum=env.curriculum)
        assert info["iteration"] == 2
        export_policy(alg.model, tmp_path / "policy.pt")
    finally:
        env.close()
