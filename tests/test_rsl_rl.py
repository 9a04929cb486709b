"""rsl-rl-lib's own OnPolicyRunner trains on LocoManipEnv through the adapter: TensorDict
observation groups, time-outs, final observations, and two real learning iterations."""

import pytest
import torch

pytest.importorskip("rsl_rl", reason="the optional extra 'rsl_rl' (rsl-rl-lib) is not installed")

from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

from wlm.learning.env import EnvConfig, LocoManipEnv
from wlm.learning.rsl_rl_adapter import RslRlVecEnv, runner_config
from wlm.sim.layout import OBS_DIM


def _env(**kw) -> RslRlVecEnv:
    return RslRlVecEnv(LocoManipEnv(EnvConfig(n_envs=4, n_threads=1, **kw)))


def test_observation_groups_time_outs_and_final_observations():
    v = _env(episode_length_s=0.1)  # 5 control steps: every world times out at step 5
    try:
        obs = v.get_observations()
        assert isinstance(obs, TensorDict) and set(obs.keys()) == {"policy", "critic"}
        assert obs["policy"].shape == (4, OBS_DIM) and obs["policy"].dtype == torch.float32
        for step in range(1, 6):
            before = obs
            snapshot = before["policy"].clone()
            obs, rew, dones, extras = v.step(torch.zeros(4, v.num_actions))
            # the previous observation is left as it was (rsl_rl stores it after the step)
            assert torch.equal(before["policy"], snapshot)
            assert rew.shape == (4,) and dones.dtype == torch.long
            assert extras["costs"].shape == (4, 3) and extras["log"]
            timed_out = extras["time_outs"]
            if step < 5:
                assert not dones.any() and not timed_out.any()
                assert torch.equal(extras["final_obs"]["policy"], obs["policy"])
        falls = dones.bool() & ~timed_out.bool()
        assert timed_out.bool().any() and torch.equal(dones.bool(), timed_out.bool() | falls)
        # a reset world starts afresh: its final observation is not the new episode's first
        assert (v.episode_length_buf == 0).all()
        assert not torch.allclose(extras["final_obs"]["policy"], obs["policy"])
        v.episode_length_buf = torch.tensor([0, 1, 2, 3])
        assert v.env.episode_step.tolist() == [0, 1, 2, 3]
    finally:
        v.close()


def test_on_policy_runner_learns_two_iterations(tmp_path):
    torch.manual_seed(0)
    v = _env(episode_length_s=0.2)
    try:
        cfg = runner_config(num_steps_per_env=12, hidden_dims=(32, 32), num_learning_epochs=1,
                            num_mini_batches=2)
        runner = OnPolicyRunner(v, cfg, log_dir=str(tmp_path), device="cpu")
        before = [p.detach().clone() for p in runner.alg.actor.parameters()]
        runner.learn(num_learning_iterations=2)
        assert runner.current_learning_iteration == 1
        after = list(runner.alg.actor.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, after))
        assert (tmp_path / "model_1.pt").is_file()
        action = runner.alg.actor(v.get_observations())
        assert action.shape == (4, 12) and torch.isfinite(action).all()
        # the actor read the "policy" group, the critic the true observation
        assert cfg["obs_groups"] == {"actor": ["policy"], "critic": ["critic"]}
    finally:
        v.close()
