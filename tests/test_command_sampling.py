import numpy as np
import pytest

from wlm.sim.rollout import sample_velocity_commands


def test_shares_of_still_and_turning_episodes():
    vx, wz = sample_velocity_commands(np.random.default_rng(0), 20000, (-1.0, 1.0), (-0.5, 0.5),
                                      still_fraction=0.1, turn_fraction=0.2)
    still = (vx == 0) & (wz == 0)
    turning = (vx == 0) & (wz != 0)
    assert abs(still.mean() - 0.1) < 0.01
    assert abs(turning.mean() - 0.9 * 0.2) < 0.01  # still episodes stay still
    moving = vx != 0
    assert vx[moving].min() >= -1.0 and vx[moving].max() <= 1.0 and np.abs(wz).max() <= 0.5


def test_no_shares_draw_exactly_the_uniform_stream():
    a = sample_velocity_commands(np.random.default_rng(3), 50, (-2.0, 2.0), (-0.5, 0.5))
    rng = np.random.default_rng(3)
    np.testing.assert_array_equal(a[0], rng.uniform(-2.0, 2.0, 50))
    np.testing.assert_array_equal(a[1], rng.uniform(-0.5, 0.5, 50))


def test_bad_share_is_refused():
    with pytest.raises(ValueError, match="turn_fraction must lie in"):
        sample_velocity_commands(np.random.default_rng(0), 3, (0, 1), (0, 1), turn_fraction=1.5)
