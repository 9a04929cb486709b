"""Reward-aware curriculum: widens by its step over 90 % of the max reward, never narrows."""

import numpy as np
import pytest
import torch

from wlm.learning.config import ConfigError
from wlm.learning.curriculum import CurriculumConfig, RewardCurriculum


def test_widens_per_axis_on_success_and_never_narrows():
    cur = RewardCurriculum(CurriculumConfig(start_std=(0.05, 0.05, 0.05),
                                            step=(0.5, 0.1, 0.1), max_std=(0.25, 0.2, 0.35)))
    assert cur.std.tolist() == pytest.approx([0.05, 0.05, 0.05])
    assert not cur.update(0.9)  # exactly 90 %: not above
    assert not cur.update(0.2)
    assert cur.update(0.95)
    assert cur.std.tolist() == pytest.approx([0.25, 0.15, 0.15]) and cur.level == 1
    history = [cur.std]
    for r in (0.1, 0.99, 0.0, 0.97, 0.5, 0.99, 0.99):
        cur.update(r)
        history.append(cur.std)
    for a, b in zip(history[:-1], history[1:]):
        assert np.all(b >= a)  # never narrows
    assert cur.std.tolist() == pytest.approx([0.25, 0.2, 0.35])  # saturates at max_std
    assert not cur.update(1.0)  # nothing left to widen


def test_cooldown_and_custom_max_reward():
    cur = RewardCurriculum(CurriculumConfig(max_reward=2.0, cooldown_updates=2))
    assert not cur.update(1.7) and cur.update(1.81)
    assert not cur.update(2.0) and not cur.update(2.0)  # cooling down
    assert cur.update(2.0) and cur.level == 2


def test_state_dict_round_trip_and_sampling():
    cur = RewardCurriculum()
    cur.update(1.0)
    other = RewardCurriculum()
    other.load_state_dict(cur.state_dict())
    assert other.std.tolist() == cur.std.tolist() and other.level == 1
    x = other.sample(np.random.default_rng(0), 20000)
    assert x.shape == (20000, 3)
    # N(0, std) clipped (not truncated) at 2 std: the sample std is about 0.96 std
    assert np.allclose(x.std(0), 0.96 * other.std, rtol=0.03)
    assert np.all(np.abs(x) <= 2.0 * other.std + 1e-12)
    t = other.sample(torch.Generator().manual_seed(0), 5)
    assert isinstance(t, torch.Tensor) and t.shape == (5, 3)
    with pytest.raises(ConfigError):
        CurriculumConfig.from_dict({"steps": [0.5, 0.1, 0.1]})
    assert CurriculumConfig.from_dict({"step": [0.1, 0.1, 0.1]}).step == (0.1, 0.1, 0.1)


def _sharpening(**cfg):
    from wlm.learning.curriculum import KernelSharpening, KernelSharpeningConfig

    config = KernelSharpeningConfig(**{"enabled": True, "factor": 2.0, "max_gripper_pos_k": 1000.0,
                                       "max_gripper_rot_k": 50.0, "reward_fraction": 0.9,
                                       "cooldown_updates": 0, **cfg})
    return KernelSharpening(config, {"gripper_pos_tracking": 200.0, "gripper_rot_tracking": 20.0},
                            {"gripper_pos_tracking": 1.0, "gripper_rot_tracking": 2.0})


def test_kernel_sharpening_grows_k_on_a_high_reward_only():
    sh = _sharpening()
    low = {"reward/gripper_pos_tracking": 0.5, "reward/gripper_rot_tracking": 1.0}
    assert sh.update(low) == [] and sh.k == {"gripper_pos_tracking": 200.0,
                                             "gripper_rot_tracking": 20.0}
    # 0.9 of the max is not above it; the rotation term's max is its scale, 2
    assert sh.update({"reward/gripper_pos_tracking": 0.9, "reward/gripper_rot_tracking": 1.79}) == []
    assert sh.update({"reward/gripper_pos_tracking": 0.95}) == ["gripper_pos_tracking"]
    assert sh.k["gripper_pos_tracking"] == 400.0 and sh.k["gripper_rot_tracking"] == 20.0
    assert sh.update({"reward/gripper_rot_tracking": 1.9}) == ["gripper_rot_tracking"]
    high = {"reward/gripper_pos_tracking": 0.99, "reward/gripper_rot_tracking": 1.99}
    for _ in range(5):
        sh.update(high)
    assert sh.k == {"gripper_pos_tracking": 1000.0, "gripper_rot_tracking": 50.0}  # the maxima
    assert sh.level == {"gripper_pos_tracking": 3, "gripper_rot_tracking": 2}
    assert sh.update(high) == []
    log = sh.log_dict()
    assert log["sharpening/gripper_pos_tracking_k"] == 1000.0
    assert log["sharpening/gripper_rot_tracking_level"] == 2.0


def test_kernel_sharpening_cools_down_and_skips_inactive_terms():
    from wlm.learning.curriculum import KernelSharpening, KernelSharpeningConfig

    sh = _sharpening(cooldown_updates=2)
    high = {"reward/gripper_pos_tracking": 0.99}
    assert sh.update(high) and not sh.update(high) and not sh.update(high)
    assert sh.update(high) and sh.k["gripper_pos_tracking"] == 800.0
    # a term of scale 0 (the rotation term off, as in Table I) is never sharpened
    off = KernelSharpening(KernelSharpeningConfig(enabled=True),
                           {"gripper_pos_tracking": 200.0, "gripper_rot_tracking": 20.0},
                           {"gripper_pos_tracking": 1.0, "gripper_rot_tracking": 0.0})
    assert off.terms == ("gripper_pos_tracking",)


def test_kernel_sharpening_config_is_off_by_default_and_checks_ranges():
    from wlm.learning.curriculum import KernelSharpeningConfig
    from wlm.learning.env import EnvConfig

    assert not EnvConfig().kernel_sharpening.enabled
    for bad in ({"factor": 1.0}, {"reward_fraction": 1.0}, {"reward_fraction": 0.0},
                {"max_gripper_pos_k": 0.0}, {"max_gripper_rot_k": -1.0},
                {"cooldown_updates": -1}, {"factors": 2.0}):
        with pytest.raises(ConfigError):
            KernelSharpeningConfig.from_dict(bad)


def test_kernel_sharpening_applies_to_the_rewards_and_round_trips(tmp_path):
    from wlm.learning.checkpoint import load_checkpoint, save_checkpoint
    from wlm.learning.curriculum import KernelSharpening, KernelSharpeningConfig
    from wlm.learning.networks import NetworkConfig
    from wlm.learning.p3o import P3OConfig, make_acppo
    from wlm.learning.ppo import PPOConfig
    from wlm.learning.rewards import RewardConfig, RewardInputs, RewardScales, RewardSet
    from wlm.sim.layout import OBS_DIM

    rewards = RewardSet(RewardConfig(gripper_pos_k=200.0,
                                     scales=RewardScales(gripper_rot_tracking=1.0)))
    cfg = KernelSharpeningConfig(enabled=True, factor=2.0, cooldown_updates=3)
    sh = KernelSharpening.for_rewards(cfg, rewards)
    assert sh.k == {"gripper_pos_tracking": 200.0, "gripper_rot_tracking": 5.0}
    sh.update({"reward/gripper_pos_tracking": 0.99})
    sh.apply(rewards)
    one_cm = RewardInputs(p_ee=np.array([[0.3, 0.0, 0.2]]), p_ee_cmd=np.array([[0.31, 0.0, 0.2]]))
    value = rewards.kernels["gripper_pos_tracking"](one_cm)
    assert value == pytest.approx(np.exp(-400.0 * 0.01 ** 2))

    def net():
        return make_acppo(OBS_DIM, 12, 4, NetworkConfig(actor_hidden=(8,), critic_hidden=(8,)),
                          PPOConfig(num_steps_per_env=2), P3OConfig())

    path = save_checkpoint(tmp_path / "ck.pt", net(), extra={"kernel_sharpening": sh.state_dict()})
    saved = load_checkpoint(path, net())["extra"]["kernel_sharpening"]
    with pytest.raises(ValueError, match="sharpens"):  # a run without the rotation term
        KernelSharpening.for_rewards(cfg, RewardSet(RewardConfig())).load_state_dict(saved)
    again = KernelSharpening.for_rewards(cfg, RewardSet(rewards.cfg))
    again.load_state_dict(saved)
    assert again.state_dict() == sh.state_dict()
    # the cooldown came back too: the next three high updates change nothing
    assert [again.update({"reward/gripper_pos_tracking": 0.99}) for _ in range(4)] == [
        [], [], [], ["gripper_pos_tracking"]]
