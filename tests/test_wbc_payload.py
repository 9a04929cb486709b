"""The untold load in the gripper: the model carrying it, its estimate from the arm servos'
effort (on the model and in closed loop), and what it buys the speed loop."""

import numpy as np
import pinocchio as pin
import pytest

from wlm.sim.layout import CMD_VX
from wlm.wbc.config import WbcConfig
from wlm.wbc.model import LWA, RobotModel
from wlm.wbc.payload import PayloadEstimator


@pytest.fixture()
def rm():
    return RobotModel()


def _grasp_point(rm, q):
    pin.forwardKinematics(rm.model, rm.data, q)
    pin.updateFramePlacements(rm.model, rm.data)
    return rm.data.oMf[rm.grasp_frame].translation.copy()


def test_the_model_carries_a_point_mass_at_the_grasp_point(rm):
    q = rm.neutral_stance()
    com0 = pin.centerOfMass(rm.model, rm.data, q).copy()
    m0 = rm.total_mass
    grip = _grasp_point(rm, q)
    rm.set_payload(1.2)
    com1 = pin.centerOfMass(rm.model, rm.data, q)
    np.testing.assert_allclose(com1, (m0 * com0 + 1.2 * grip) / (m0 + 1.2), atol=1e-12)
    assert rm.total_mass == pytest.approx(m0 + 1.2)
    assert rm.update(q, np.zeros(rm.nv)).body_mass == pytest.approx(m0 + 1.2 - rm.wheel_mass)
    rm.set_payload(0.0)
    np.testing.assert_allclose(pin.centerOfMass(rm.model, rm.data, q), com0, atol=1e-12)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="payload mass"):
            rm.set_payload(bad)


def _static_step(rm, est, q, loaded):
    """One step of a robot standing still whose servos hold the `loaded` model's arm: the
    servo targets that give its static torques, then the update."""
    av = rm.arm_v
    v = np.zeros(rm.nv)
    tau = pin.rnea(loaded.model, loaded.data, q, v, v)[av]
    target = q[rm.arm_q] + tau / est.kp
    pin.computeAllTerms(rm.model, rm.data, q, v)
    M = rm.data.M
    M = np.triu(M) + np.triu(M, 1).T
    jz = pin.getFrameJacobian(rm.model, rm.data, rm.grasp_frame, LWA)[2, av]
    est.update(q[rm.arm_q], v[av], v, M[av], rm.data.nle[av], jz)
    est.applied(target)
    rm.set_payload(est.mass)


def test_the_estimate_recovers_a_load_from_the_servo_torques(rm):
    cfg = WbcConfig()
    est = PayloadEstimator(cfg, rm.arm_effort)
    q = rm.neutral_stance()
    loaded = RobotModel()
    loaded.set_payload(0.8)
    for k in range(200):  # 4 s at 50 Hz
        _static_step(rm, est, q, loaded)
        if k == 0:
            assert est.mass == 0.0  # the first step has no applied targets yet
    assert est.mass == pytest.approx(0.8, rel=0.02)
    est.reset()
    assert est.mass == 0.0


def test_a_residual_off_the_load_direction_and_a_saturated_servo_teach_nothing(rm):
    cfg = WbcConfig()
    est = PayloadEstimator(cfg, rm.arm_effort)
    n = len(rm.arm_v)
    q, qd, v = np.zeros(n), np.zeros(n), np.zeros(rm.nv)
    jz = np.array([0.0, 0.4, 0.2, 0.0, 0.1, 0.0])
    off = np.array([1.0, 0.0, 0.0, 0.5, 0.0, 0.3])  # orthogonal to jz
    M = np.zeros((n, rm.nv))
    est.update(q, qd, v, M, np.zeros(n), jz)
    est.applied(q + off / est.kp)  # servo torques along `off` only
    est.update(q, qd, v, M, np.zeros(n), jz)
    assert est.mass == 0.0
    est.applied(q + 2 * rm.arm_effort / est.kp)  # beyond every joint's effort
    est.update(q, qd, v, M, -jz, jz)
    assert est.mass == 0.0
    est.applied(q)  # the same residual, servos within their effort: it learns
    est.update(q, qd, v, M, -cfg.gravity * jz, jz)
    assert est.mass > 0.0


def _drive(mass, cfg, seconds=5.0, vx=0.4):
    """One world with `mass` kg at the grasp point that the WBC is not told about, commanded
    `vx` [m/s]; (estimates per step, forward speed per step)."""
    from wlm.sim import SimConfig, make_world
    from wlm.wbc.batched import BatchedWbc

    with make_world(SimConfig(n_envs=1, seed=0, n_threads=1)) as world:
        world.set_payload(np.array([mass]))
        obs = world.reset()
        ctrl = BatchedWbc(1, cfg)
        ctrl.reset(np.arange(1), world.state())
        commands = world.nominal_commands()[None].copy()
        commands[0, CMD_VX] = vx
        world.set_commands(commands)
        wbc, masses, speeds = ctrl.controllers[0], [], []
        for _ in range(int(seconds / world.control_dt)):
            obs = world.step(ctrl.act(obs, world.state(), commands))
            masses.append(wbc.rm.payload)
            speeds.append(wbc.info.forward_speed)
    return np.array(masses), np.array(speeds)


def test_the_wbc_finds_an_untold_load_in_closed_loop_and_holds_its_speed():
    """1.5 kg in the gripper: within 2 s the estimate is within 20 % of it, and the speed
    over the last 2 s is held where the WBC blind to the load overspeeds."""
    masses, speeds = _drive(1.5, WbcConfig())
    assert masses[100] == pytest.approx(1.5, rel=0.2)  # 2 s
    assert masses[-50:] == pytest.approx(1.5, rel=0.05)
    _, blind = _drive(1.5, WbcConfig.preset("no_estimate"))
    err, err_blind = np.abs(speeds[-100:] - 0.4).mean(), np.abs(blind[-100:] - 0.4).mean()
    assert err < 0.05 < err_blind


def test_the_estimate_stays_near_zero_without_a_load():
    masses, _ = _drive(0.0, WbcConfig(), seconds=3.0)
    assert masses.max() < 0.1
