import numpy as np
import pytest

from wlm.sim import SimConfig, make_world
from wlm.sim.perception import LatencyBuffer
from wlm.sim.randomization import RANDOMIZATION_PRESETS, DomainRandomizer, RandomizationConfig

ROBUST = RandomizationConfig.preset("robust")


@pytest.fixture()
def world():
    w = make_world(SimConfig(n_envs=6, n_threads=1, seed=0))
    yield w
    w.close()


def _draws(world, seed, level=1.0):
    r = DomainRandomizer(world, ROBUST, np.random.default_rng(seed))
    r.level = level
    r.reset(np.arange(world.n_envs))
    d = r.draws
    return np.concatenate([d.friction, d.payload_kg, d.mass_scale, d.motor_strength.ravel(),
                           d.velocity_noise, d.joint_noise, d.latency_steps])


def test_draws_are_seeded_and_reproducible(world):
    np.testing.assert_array_equal(_draws(world, 5), _draws(world, 5))
    assert np.abs(_draws(world, 5) - _draws(world, 6)).max() > 0


def test_draws_stay_inside_their_ranges_and_shrink_with_the_level(world):
    r = DomainRandomizer(world, ROBUST, np.random.default_rng(0))
    for _ in range(20):
        r.reset(np.arange(world.n_envs))
        d = r.draws
        assert ((0.3 <= d.friction) & (d.friction <= 1.2)).all()
        assert ((0 <= d.payload_kg) & (d.payload_kg <= 1.5)).all()
        assert ((0.85 <= d.motor_strength) & (d.motor_strength <= 1.1)).all()
        assert set(d.latency_steps.tolist()) <= {0, 1, 2}
    r.level = 0.0
    r.reset(np.arange(world.n_envs))
    np.testing.assert_allclose(r.draws.friction, 1.0)
    np.testing.assert_allclose(r.draws.payload_kg, 0.0)
    assert ROBUST.range_at("friction", 0.5) == pytest.approx((0.65, 1.1))


def test_payload_and_friction_reach_the_physics(world):
    r = DomainRandomizer(world, RandomizationConfig(payload_kg=(1.0, 1.5), friction=(0.3, 0.5)),
                         np.random.default_rng(0))
    r.reset(np.arange(world.n_envs))
    for i, m in enumerate(world._models):
        assert m.body_mass.sum() == pytest.approx(world.total_mass + r.draws.payload_kg[i])
        assert m.geom_friction[world._floor_geom, 0] == pytest.approx(r.draws.friction[i])
    # the friction reaches the contact: a wheel spun on the ground slips more on ice
    slips = []
    for mu in (1.0, 0.3):
        world.reset()
        world.set_friction(np.full(world.n_envs, mu))
        for _ in range(10):
            world.step(np.tile([0, 0, 0, 0, 20.0, 20.0, *world.qpos[0, -8:-2]], (world.n_envs, 1)))
        slips.append(np.abs(world.signals().wheel_slip).mean())
    assert slips[1] > 2 * slips[0]


def test_pushes_come_at_random_times_and_change_the_speed(world):
    cfg = RandomizationConfig(push_impulse_Ns=(10.0, 10.0), push_interval_s=0.1)
    r = DomainRandomizer(world, cfg, np.random.default_rng(0))
    r.reset(np.arange(world.n_envs))
    v0 = world.qvel[:, :2].copy()
    step = np.zeros(world.n_envs, int)
    for k in range(30):
        step[:] = k
        r.before_step(step)
        if r.pushes_applied:
            break
    pushed = np.linalg.norm(world.qvel[:, :2] - v0, axis=1) > 1e-6
    assert pushed.any() and r.pushes_applied == pushed.sum()
    np.testing.assert_allclose(np.linalg.norm(world.qvel[pushed, :2] - v0[pushed], axis=1),
                               10.0 / world.total_mass)


def test_perception_noise_and_latency_per_world(world):
    cfg = RandomizationConfig(velocity_noise=(0.0, 0.1), latency_steps=(0, 2))
    r = DomainRandomizer(world, cfg, np.random.default_rng(1))
    r.reset(np.arange(world.n_envs))
    r.draws.velocity_noise[:] = [0, 0, 0, 0.1, 0.1, 0.1]
    r._latency.set_delay([0, 1, 2, 0, 0, 0])
    base = world.observe()
    seen = []
    for k in range(4):  # the base height column stands for "which step was measured"
        obs = base.copy()
        obs[:, 0] += k
        seen.append(r.perceive(obs)[0])
    np.testing.assert_array_equal(seen[3][:3, 0], base[:3, 0] + [3, 2, 1])  # 0, 1, 2 steps late
    np.testing.assert_allclose(seen[3][:3, 1:], base[:3, 1:], atol=1e-12)  # noise-free worlds
    assert np.abs(seen[3][3:, 1:] - base[3:, 1:]).max() > 1e-3  # noisy worlds


def test_noisy_rows_take_each_worlds_own_noise(world):
    """noisy(obs, ids): the rows of those worlds alone, each with its own episode's noise."""
    cfg = RandomizationConfig(velocity_noise=(0.0, 0.1))
    r = DomainRandomizer(world, cfg, np.random.default_rng(1))
    r.reset(np.arange(world.n_envs))
    r.draws.velocity_noise[:] = [0, 0, 0, 0.1, 0.1, 0.1]
    r.draws.joint_noise[:] = 0.0
    obs = world.observe()
    ids = np.array([1, 4])
    out = r.noisy(obs, ids)
    assert out.shape == (2, obs.shape[1])
    np.testing.assert_allclose(out[0], obs[1], atol=1e-12)  # world 1 draws no noise
    assert np.abs(out[1] - obs[4]).max() > 1e-3  # world 4 does


def test_latency_buffer_refills_a_reset_world():
    buf = LatencyBuffer(2, 2)
    buf.set_delay([2, 2])
    for k in range(3):
        buf(np.full((2, 1), float(k)))
    buf.reset([1])
    (out,) = buf(np.full((2, 1), 9.0))
    assert out[0, 0] == 1.0 and out[1, 0] == 9.0  # world 1 never sees its old episode


def test_bad_ranges_are_clear_errors():
    with pytest.raises(ValueError, match="friction"):
        RandomizationConfig(friction=(1.2, 0.3))
    with pytest.raises(ValueError, match="unknown randomization preset"):
        RandomizationConfig.preset("icy")
    assert not RANDOMIZATION_PRESETS["none"].enabled and ROBUST.enabled


def test_a_nominal_fraction_of_episodes_draws_the_nominal_world(world):
    cfg = RandomizationConfig(friction=(0.3, 0.5), latency_steps=(1, 2), push_impulse_Ns=(5, 10),
                              push_interval_s=1.0, nominal_fraction=0.5)
    r = DomainRandomizer(world, cfg, np.random.default_rng(2))
    nominal = []
    for _ in range(10):
        r.reset(np.arange(world.n_envs))
        calm = r.draws.friction == 1.0
        assert (r.draws.latency_steps[calm] == 0).all() and np.isinf(r._next_push[calm]).all()
        assert ((r.draws.friction[~calm] <= 0.5) & (r.draws.latency_steps[~calm] >= 1)).all()
        nominal.append(calm.mean())
    assert 0.3 < np.mean(nominal) < 0.7
