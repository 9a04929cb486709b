"""Wheel slip (rim speed - hub speed): the pure function, MuJoCo's sensors and the WBC's model."""

import mujoco
import numpy as np

from conftest import random_mj_state
from wlm.robot_description import DEFAULT_SPEC
from wlm.robot_description.loaders import load_pinocchio
from wlm.robot_description.state_mapping import StateMapping
from wlm.sim.wheel_slip import wheel_heading, wheel_slip

R = DEFAULT_SPEC.params.wheel_radius


def test_heading_and_slip_of_simple_motions():
    axis = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # axle along world y, along world x
    np.testing.assert_allclose(wheel_heading(axis), [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    w = 5.0  # [rad/s] positive spin about the axle
    rolling = wheel_slip(np.array([w * R, 0.0, 0.0]), np.array([0.0, w, 0.0]), axis[0], R)
    spinning = wheel_slip(np.zeros(3), np.array([0.0, w, 0.0]), axis[0], R)
    skidding = wheel_slip(np.array([w * R, 0.0, 0.0]), np.zeros(3), axis[0], R)
    sideways = wheel_slip(np.array([0.0, 0.7, 0.0]), np.zeros(3), axis[0], R)  # lateral: not slip
    np.testing.assert_allclose([rolling, spinning, skidding, sideways], [0.0, w * R, -w * R, 0.0],
                               atol=1e-12)


def _sensor(m, d, name):
    s = m.sensor(name)
    return d.sensordata[s.adr[0]:s.adr[0] + s.dim[0]].copy()


def test_mujoco_sensors_read_slip_like_the_wbc_model(mj_model):
    """The MJCF's wheel frame sensors and the WBC's Pinocchio kinematics agree on rim and hub
    speeds in random states (joint order, axes and signs are the two models' own)."""
    from wlm.wbc.model import RobotModel

    rm = RobotModel(model=load_pinocchio())
    mapping = StateMapping(mj_model, rm.model)
    rng = np.random.default_rng(5)
    d = mujoco.MjData(mj_model)
    for _ in range(10):
        qpos, qvel = random_mj_state(mj_model, rng)
        yaw = rng.uniform(-np.pi, np.pi)  # upright base: the legs swing in the sagittal plane,
        qpos[3:7] = np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)  # so both wheels stay upright
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(mj_model, d)
        slip_mj = [wheel_slip(*(_sensor(mj_model, d, f"{n}_{k}") for k in ("linvel", "angvel", "axis")), R)
                   for n in DEFAULT_SPEC.wheel_links]
        kin = rm.update(mapping.q_mj_to_pin(qpos), mapping.v_mj_to_pin(qpos, qvel))
        # the WBC measures hub speed along its yaw heading, the sensors along each wheel's own:
        # the same while the wheels are upright
        np.testing.assert_allclose(slip_mj, kin.rim_speed - kin.hub_speed, atol=1e-9)


def test_world_signal_reads_zero_when_rolling_and_rim_speed_when_lifted():
    from wlm.sim import SimConfig, make_world

    with make_world(SimConfig(n_envs=2, n_threads=1, seed=0)) as world:
        world.reset()
        qpos, qvel = world.qpos.copy(), world.qvel.copy()
        # world 0 rolls forwards on the ground at 0.4 m/s; world 1 hangs 0.2 m up, wheels spinning
        idx = [world.model.joint(n).dofadr[0] for n in DEFAULT_SPEC.wheel_joints]
        yaw = world.signals().base_yaw[0]
        qvel[0, 0:2] = 0.4 * np.cos(yaw), 0.4 * np.sin(yaw)
        qvel[0, idx] = 0.4 / R
        qpos[1, 2] += 0.2
        qvel[1, idx] = 10.0
        world.set_state(qpos, qvel)
        slip = world.signals().wheel_slip
        np.testing.assert_allclose(slip[0], 0.0, atol=0.02)
        np.testing.assert_allclose(slip[1], 10.0 * R, rtol=0.02)
