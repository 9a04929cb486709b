"""Reward-aware curriculum: widens by its step over 90 % of the max reward, never narrows."""

import numpy as np
import pytest
import torch

from learning.config import ConfigError
from learning.curriculum import CurriculumConfig, RewardCurriculum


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
