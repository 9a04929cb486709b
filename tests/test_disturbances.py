import numpy as np
import pytest

from wlm.sim import SimConfig, make_world
from wlm.sim.disturbances import DISTURBANCE_CASES, Disturbance, Perception, disturbance
from wlm.sim.layout import OBS_DIM, OBS_SLICES


@pytest.fixture()
def world():
    w = make_world(SimConfig(n_envs=3, n_threads=1, seed=0))
    yield w
    w.close()


def test_push_changes_base_velocity_by_impulse_over_mass(world):
    d = Disturbance(push_impulse=13.708, push_times=(0.0,))
    before = world.qvel[:, 0:3].copy()
    d.before_step(0, world, np.random.default_rng(0))
    dv = np.linalg.norm(world.qvel[:, 0:2] - before[:, 0:2], axis=1)
    np.testing.assert_allclose(dv, 13.708 / world.total_mass, rtol=1e-9)
    d.before_step(1, world, np.random.default_rng(0))  # no push at other steps
    np.testing.assert_allclose(np.linalg.norm(world.qvel[:, 0:2] - before[:, 0:2], axis=1), dv)


def test_payload_and_friction_reach_the_models(world):
    Disturbance(payload=1.5, friction=0.3).setup(world)
    body = world._payload_body
    for m in world._models:
        assert m.body_mass[body] == pytest.approx(world.model.body_mass[body] + 1.5)
        assert m.geom_friction[world._floor_geom, 0] == 0.3
        wheel = m.geom("l_tire_geom").id
        assert m.geom_friction[wheel, 0] == 0.3  # contact friction is the max of the pair


def test_wheel_ground_contacts_get_the_set_friction():
    import mujoco

    with make_world(SimConfig(n_envs=1, n_threads=1, seed=0)) as w:
        w.set_friction(0.3)
        m = w._models[0]
        d = mujoco.MjData(m)
        d.qpos[:] = w.qpos[0]
        mujoco.mj_forward(m, d)
        wheel_contacts = [c for c in d.contact[:d.ncon] if "tire" in m.geom(c.geom2).name
                          or "tire" in m.geom(c.geom1).name]
        assert len(wheel_contacts) == 2
        assert all(c.friction[0] == pytest.approx(0.3) for c in wheel_contacts)


def test_noise_is_consistent_between_observation_and_state(world):
    p = Perception(Disturbance(velocity_noise=0.1, joint_noise=0.01))
    obs, state = p(world.observe(), world.state(), world, np.random.default_rng(1))
    np.testing.assert_allclose(obs[:, OBS_SLICES["arm_q"]], state.qpos[:, world.state_index.arm_q])
    np.testing.assert_allclose(obs[:, OBS_SLICES["leg_qd"]], state.qvel[:, world.state_index.leg_v])
    np.testing.assert_allclose(world.mapping.q_pin_to_mj(state.q), state.qpos, atol=1e-12)
    assert np.abs(obs - world.observe()).max() > 1e-3


def test_latency_delays_by_whole_steps(world):
    p = Perception(Disturbance(latency_steps=2))
    seen = [p(np.full((3, OBS_DIM), float(k)), world.state(), world, None)[0][0, 0] for k in range(5)]
    assert seen == [0.0, 0.0, 0.0, 1.0, 2.0]


def test_named_cases():
    assert disturbance("push_10Ns").push_impulse == 10.0
    assert "nominal" in DISTURBANCE_CASES
    with pytest.raises(KeyError, match="known"):
        disturbance("earthquake")


def test_custom_cases_from_key_value_pairs():
    d = disturbance("push=11,payload=1.2,latency=1,friction=0.4")
    assert (d.push_impulse, d.payload, d.latency_steps, d.friction) == (11.0, 1.2, 1, 0.4)
    assert d.name == "push=11,payload=1.2,latency=1,friction=0.4" and d.perturbs_perception
    for bad, match in (("wind=3", "key=value with a key of"), ("push=-1", "finite number >= 0"),
                       ("latency=1.5", "wants a int"), ("friction=0", "and > 0"),
                       ("push=nan", "finite")):
        with pytest.raises(KeyError, match=match):
            disturbance(bad)
