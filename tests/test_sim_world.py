"""The batched world: observation layout, action layout, determinism, state export, bad input."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim import OBS_DIM, SimConfig, make_world
from wlm.sim.action import ActionError
from wlm.sim.layout import ACTION_NAMES, OBS_SLICES


@pytest.fixture(scope="module")
def world():
    with make_world(SimConfig(n_envs=4, n_threads=2, seed=3)) as w:
        yield w


def _hold(world):
    a = np.zeros((world.n_envs, 12))
    a[:, 6:] = world.qpos[:, world.state_index.arm_q]
    return a


def test_observation_slices_match_pinocchio(world, mj_model, pin_model, mapping):
    """Set a known state, then recompute every observation entry independently with Pinocchio."""
    from conftest import random_mj_state

    rng = np.random.default_rng(7)
    states = [random_mj_state(mj_model, rng) for _ in range(world.n_envs)]
    qpos = np.stack([s[0] for s in states])
    qvel = np.stack([s[1] for s in states])
    world.set_state(qpos, qvel)
    cmds = rng.normal(size=(world.n_envs, 8))
    world.set_commands(cmds)
    obs = world.observe()
    assert obs.shape == (world.n_envs, OBS_DIM)
    data = pin_model.createData()
    mount = np.array(DEFAULT_SPEC.params.arm_mount_xyz)
    for k in range(world.n_envs):
        q, v = mapping.q_mj_to_pin(qpos[k]), mapping.v_mj_to_pin(qpos[k], qvel[k])
        pin.forwardKinematics(pin_model, data, q, v)
        pin.updateFramePlacements(pin_model, data)
        R = data.oMi[1].rotation
        yaw = np.arctan2(R[1, 0], R[0, 0])
        R_yaw = Rotation.from_euler("z", yaw).as_matrix()
        o = {name: obs[k, s] for name, s in OBS_SLICES.items()}
        np.testing.assert_allclose(o["base_height"], q[2], atol=1e-12)
        base_vel = pin.getVelocity(pin_model, data, 1, pin.LOCAL)
        np.testing.assert_allclose(o["base_lin_vel_body"], base_vel.linear, atol=1e-10)
        np.testing.assert_allclose(o["base_ang_vel_body"], base_vel.angular, atol=1e-10)
        np.testing.assert_allclose(o["projected_gravity_body"], R.T @ [0, 0, -1], atol=1e-12)

        def jq(names, q=q):
            return [q[pin_model.joints[pin_model.getJointId(n)].idx_q] for n in names]

        def jv(names, v=v):
            return [v[pin_model.joints[pin_model.getJointId(n)].idx_v] for n in names]

        s = DEFAULT_SPEC
        np.testing.assert_allclose(o["leg_q"], jq(s.leg_joints), atol=1e-12)
        np.testing.assert_allclose(o["leg_qd"], jv(s.leg_joints), atol=1e-12)
        np.testing.assert_allclose(o["wheel_qd"], jv(s.wheel_joints), atol=1e-12)
        np.testing.assert_allclose(o["arm_q"], jq(s.arm_joints), atol=1e-12)
        np.testing.assert_allclose(o["arm_qd"], jv(s.arm_joints), atol=1e-12)
        grip = data.oMf[pin_model.getFrameId(s.gripper_frame)]
        np.testing.assert_allclose(o["gripper_pos_arm"],
                                   R_yaw.T @ (grip.translation - q[0:3]) - mount, atol=1e-10)
        np.testing.assert_allclose(
            Rotation.from_rotvec(o["gripper_rotvec_yaw"]).as_matrix(), R_yaw.T @ grip.rotation,
            atol=1e-9)
        np.testing.assert_allclose(
            obs[k, OBS_SLICES["cmd_vx"].start:OBS_SLICES["cmd_gripper_rotvec_yaw"].stop], cmds[k],
            atol=0)
        world_vel = pin.getVelocity(pin_model, data, 1, pin.LOCAL_WORLD_ALIGNED)
        sig = world.signals()
        np.testing.assert_allclose(sig.base_vel_yaw[k], R_yaw.T @ world_vel.linear, atol=1e-10)
        np.testing.assert_allclose(sig.yaw_rate[k], world_vel.angular[2], atol=1e-10)


@pytest.mark.parametrize("k", range(12))
def test_each_action_entry_drives_the_joint_it_names(k):
    """Perturb one action entry from a held pose: its own joint moves the most, the right way."""
    with make_world(SimConfig(n_envs=2, n_threads=1, seed=0)) as w:
        w.reset()
        lifted = np.tile(w.qpos[0], (2, 1))  # two identical worlds
        lifted[:, 2] += 0.3  # in the air: no ground reaction hides the joint's response
        w.set_state(lifted, np.zeros_like(w.qvel))
        base = _hold(w)
        base[:, 0:4] = 0.0
        name = ACTION_NAMES[k]
        adr = w.model.joint(name).qposadr[0]
        q0 = w.qpos[:, adr].copy()
        action = base.copy()
        action[1, k] += 2.0 if k < 6 else 0.3  # world 1 pushed, world 0 as reference
        w.step(action)
        w.step(action)
        moved = w.qpos[1] - w.qpos[0]
        joint_adr = [w.model.joint(n).qposadr[0] for n in ACTION_NAMES]
        assert np.argmax(np.abs(moved[joint_adr])) == k, name
        assert (w.qpos[1, adr] - q0[1]) > 0, name  # positive command, positive motion


def test_same_seed_same_trajectory_and_seeds_differ():
    def run(seed):
        with make_world(SimConfig(n_envs=3, n_threads=2, seed=seed)) as w:
            obs = [w.reset()]
            for _ in range(10):
                obs.append(w.step(_hold(w)))
            return np.stack(obs)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[0] - c[0]).max() > 1e-3


def test_reset_randomises_within_limits_and_on_the_ground(world):
    obs = world.reset()
    lo, hi = DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints)
    assert (obs[:, OBS_SLICES["arm_q"]] >= np.array(lo)).all()
    assert (obs[:, OBS_SLICES["arm_q"]] <= np.array(hi)).all()
    sig = world.signals()
    wheel_z = []
    import mujoco

    d = mujoco.MjData(world.model)
    for k in range(world.n_envs):
        d.qpos[:] = world.qpos[k]
        mujoco.mj_kinematics(world.model, d)
        wheel_z.append(min(d.body(n).xpos[2] for n in DEFAULT_SPEC.wheel_links))
    np.testing.assert_allclose(wheel_z, DEFAULT_SPEC.params.wheel_radius, atol=1e-9)
    assert np.isfinite(sig.arm_com_world).all()


def test_state_export_is_pinocchio_convention(world, mapping):
    world.reset()
    world.step(_hold(world))
    st = world.state()
    assert st.q.shape == (world.n_envs, mapping.nq_pin)
    np.testing.assert_allclose(st.q[:, 3:7], st.qpos[:, [4, 5, 6, 3]], atol=0)
    np.testing.assert_allclose(mapping.q_pin_to_mj(st.q), st.qpos, atol=1e-12)
    assert (st.time > 0).all()


def test_gripper_opens_and_closes():
    with make_world(SimConfig(n_envs=2, n_threads=1)) as w:
        w.reset()
        w.set_gripper(np.array([0.0, 1.0]))
        for _ in range(15):
            w.step(_hold(w))
        f = w.model.joint("finger_l").qposadr[0]
        assert w.qpos[0, f] < 0.005 and w.qpos[1, f] > 0.03


def test_torques_are_clipped_and_speed_limited(world):
    world.reset()
    a = _hold(world)
    a[:, 0:6] = 1e4
    world.step(a)
    assert np.abs(world.signals().applied_torque).max() <= 35.0 + 1e-12
    qpos, qvel = world.qpos.copy(), world.qvel.copy()
    wheel = world.model.joint("l_wheel").dofadr[0]
    qvel[:, wheel] = 25.0  # beyond the 20 rad/s limit
    world.set_state(qpos, qvel)
    world.step(a)
    assert world.signals().applied_torque[:, 4].max() == 0.0


@pytest.mark.parametrize("bad, match", [
    (np.zeros((4, 11)), "shape"),
    (np.zeros(12), "shape"),
    (np.zeros((4, 12), dtype=int), "floating"),
    (np.full((4, 12), np.nan), "non-finite"),
    (np.where(np.eye(4, 12) > 0, np.inf, 0.0), "non-finite"),
])
def test_bad_actions_are_rejected_before_physics(world, bad, match):
    world.reset()
    before = world.qpos.copy()
    with pytest.raises(ActionError, match=match):
        world.step(bad)
    np.testing.assert_array_equal(world.qpos, before)


def test_bad_commands_state_and_ids(world):
    with pytest.raises(ValueError, match="shape"):
        world.set_commands(np.zeros((4, 7)))
    with pytest.raises(ValueError, match="NaN"):
        world.set_commands(np.full((4, 8), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        world.set_state(np.full_like(world.qpos, np.nan), world.qvel)
    with pytest.raises(IndexError):
        world.reset(env_ids=[7])
    with pytest.raises(ValueError, match="n_envs"):
        SimConfig(n_envs=0)
    with pytest.raises(ValueError, match="backend"):
        make_world(backend="warp")


def test_bench_reports_a_ratio_from_standing_states():
    from wlm.sim.benchmark import run
    from wlm.wbc.batched import BatchedWbc

    r = run(n_envs=4, control_steps=40, n_threads=2, repeats=2, controller=BatchedWbc(4),
            driver="wbc")
    assert 0 < r.ratio_min <= r.ratio_max < 5 and r.raw_physics_steps_per_s > 0
    assert r.physics_steps_per_control == 4 and r.driver == "wbc" and r.standing_fraction == 1.0
    hold = run(n_envs=4, control_steps=5, n_threads=2, repeats=1)
    assert hold.driver == "hold" and hold.ratio_min == hold.ratio == hold.ratio_max


def test_a_snapshot_continues_bit_for_bit_in_another_world():
    """state_dict / load_state_dict carry physics, controls and per-world model variations."""
    from wlm.sim import SimConfig, make_world

    hold = lambda w: np.c_[np.zeros((3, 6)), w.qpos[:, w.state_index.arm_q]]  # noqa: E731
    with make_world(SimConfig(n_envs=3, n_threads=1, seed=0)) as a, \
            make_world(SimConfig(n_envs=3, n_threads=1, seed=5)) as b:
        a.set_payload([0.0, 1.5, 0.0], [0, 1, 2])
        a.set_friction([0.3], [2])
        a.push(np.array([[0.3, 0.0, 0.0]]), [0])
        for _ in range(5):
            a.step(hold(a))
        b.load_state_dict(a.state_dict())
        for _ in range(20):
            a.step(hold(a))
            b.step(hold(b))
        np.testing.assert_array_equal(a.qpos, b.qpos)
        np.testing.assert_array_equal(a.observe(), b.observe())
        assert b._models[2].geom_friction[b._floor_geom, 0] == 0.3
        assert b.model.geom_friction[b._floor_geom, 0] == 1.0  # the shared model untouched
    with make_world(SimConfig(n_envs=2, n_threads=1)) as c, pytest.raises(ValueError, match="batch"):
        c.load_state_dict(a.state_dict())


def test_command_error_integrals_accumulate_clip_and_reset():
    from wlm.sim.observation import CommandErrorIntegral

    with make_world(SimConfig(n_envs=2, n_threads=1, seed=0, error_integral_limits=(0.05, 0.3))) as w:
        cmd = w.nominal_commands()[None].repeat(2, 0)
        cmd[0, 0] = 0.5  # world 0 is asked to drive but is held still by zero torques below
        w.set_commands(cmd)
        w.reset()
        hold = np.c_[np.zeros((2, 6)), w.qpos[:, w.state_index.arm_q]]
        obs = w.step(hold)
        vx_int, wz_int = OBS_SLICES["vx_error_integral"], OBS_SLICES["wz_error_integral"]
        vel = w.signals().base_vel_yaw[:, 0]
        np.testing.assert_allclose(obs[:, vx_int][:, 0], w.control_dt * (vel - cmd[:, 0]), atol=1e-12)
        for _ in range(10):
            obs = w.step(hold)
        assert obs[0, vx_int][0] == pytest.approx(-0.05)  # clipped at its limit
        assert abs(obs[1, vx_int][0]) < 0.05 and np.isfinite(obs[:, wz_int]).all()
        w.reset(np.array([0]))
        assert w.observe()[0, vx_int][0] == 0.0 and w.observe()[1, vx_int][0] != 0.0
    integral = CommandErrorIntegral(1, (1.0, 0.1))
    integral.update(np.array([1.0]), np.array([1.0]), np.zeros((1, 8)), dt=0.5)
    np.testing.assert_allclose(integral.value, [[0.5, 0.1]])


def _fresh(world):
    """The world's observation and signals computed afresh, its caches emptied."""
    world._changed()
    return world.observe(), world.signals()


def test_cached_observation_follows_commands_and_resets():
    with make_world(SimConfig(n_envs=3, n_threads=1, seed=0)) as w:
        hold = np.c_[np.zeros((3, 6)), w.qpos[:, w.state_index.arm_q]]
        w.step(hold)
        w.observe()  # cache it
        cmd = w.commands
        cmd[1, 0], cmd[2, 4] = 0.7, 0.2
        w.set_commands(cmd[1:], np.array([1, 2]))
        cached = w.observe()
        np.testing.assert_array_equal(cached, _fresh(w)[0])
        w.step(hold)
        before = w.signals()
        names = [f.name for f in dataclasses.fields(before) if f.name != "clearance_of"]
        kept = {k: getattr(before, k).copy() for k in names}
        w.reset(np.array([0]))  # only world 0's rows are recomputed
        assert w.signals() is w.signals()  # one object per state
        w.step(hold)
        w.signals()
        for k in names:  # a Signals handed out keeps its values after a reset and a step
            np.testing.assert_array_equal(getattr(before, k), kept[k], k)
        w.reset(np.array([0]))
        cached, cached_sig = w.observe(), w.signals()
        obs, sig = _fresh(w)
        np.testing.assert_array_equal(cached, obs)
        for name in ("base_rot_world", "base_vel_yaw", "gripper_pos_arm", "gripper_rot_world",
                     "applied_torque", "arm_torque", "wheel_slip", "arm_clearance"):
            np.testing.assert_array_equal(getattr(cached_sig, name), getattr(sig, name), name)
        assert not np.allclose(cached_sig.base_pos_world[0], kept["base_pos_world"][0])


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.7, 2.55, 2.7, np.pi - 1e-7, np.pi])
def test_rotvec_of_matches_scipy_over_every_angle(angle):
    from wlm.sim.observation import rotvec_of

    axes = np.random.default_rng(3).normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rot = Rotation.from_rotvec(axes * angle)
    got = rotvec_of(rot.as_matrix())
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), angle, atol=1e-12)
    # the same rotation (at pi the axis sign is free): R(got)^T R = identity
    err = (Rotation.from_rotvec(got).inv() * rot).magnitude()
    assert err.max() < 1e-12
    if angle < 3.0:
        np.testing.assert_allclose(got, rot.as_rotvec(), atol=1e-12)


def test_row_cache_recomputes_only_marked_rows():
    from wlm.sim.row_cache import RowCache

    source = np.arange(6.0)
    asked = []

    def compute(rows):
        asked.append(np.arange(6)[rows].tolist())
        return {"x": source[rows] * 2}

    for cow in (False, True):
        asked.clear()
        cache = RowCache(compute, copy_on_write=cow)
        cache.mark([1])  # nothing held yet: nothing to mark
        first = cache.get()["x"]
        source[[1, 4]] = [10.0, 20.0]
        cache.mark([4])
        cache.mark([1])
        again = cache.get()["x"]
        np.testing.assert_array_equal(again, source * 2)
        assert asked == [[0, 1, 2, 3, 4, 5], [1, 4]]
        assert (first is again) != cow  # copy on write leaves the value handed out alone
        assert cache.get()["x"] is again  # nothing stale: no recomputation
        cache.clear()
        cache.get()
        assert asked[-1] == [0, 1, 2, 3, 4, 5]
        source[:] = np.arange(6.0)
