"""The balance layer's alternatives: the casadi MPC (its model, its constraints, its LQR
fallback) and the pitch-offset estimate (on the model and in closed loop with a payload)."""

import numpy as np
import pinocchio as pin
import pytest

from wlm.robot_description import DEFAULT_SPEC
from wlm.wbc.balance import BalanceController, discretise, params_from_kinematics, \
    pendulum_continuous_with_offset
from wlm.wbc.balance_mpc import BalanceMPC, discrete_linearization, param_vector
from wlm.wbc.config import WbcConfig
from wlm.wbc.model import RobotModel
from wlm.wbc.qp import QpResult


@pytest.fixture(scope="module")
def rm():
    return RobotModel()


def _balance(rm, cls, **kw):
    cfg = WbcConfig(**kw)
    b = cls(cfg, rm.wheel_mass, rm.wheel_spin_inertia, rm.wheel_armature, rm.wheel_radius)
    kin = rm.update(rm.neutral_stance(), np.zeros(rm.nv))
    b.relinearize(params_from_kinematics(kin, rm.wheel_mass, rm.wheel_spin_inertia,
                                         rm.wheel_armature, rm.wheel_radius))
    return b


def test_casadi_linearisation_is_the_hand_derived_model(rm):
    b = _balance(rm, BalanceMPC)
    Ad, Bd, Ed = (np.array(m) for m in discrete_linearization(0.02)(param_vector(b.params, 9.81)))
    A, BE = pendulum_continuous_with_offset(b.params, 9.81)
    Ad_ref, BEd = discretise(A, BE, 0.02)
    np.testing.assert_allclose(Ad, Ad_ref, atol=1e-6)
    np.testing.assert_allclose(Bd.ravel(), BEd[:, 0], atol=1e-7)
    np.testing.assert_allclose(Ed.ravel(), BEd[:, 1], atol=1e-7)


def test_unconstrained_mpc_moves_as_the_lqr(rm):
    b = _balance(rm, BalanceMPC)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(0, [0.01, 0.01, 0.05, 0.05])
        assert b._solve(x, 1e3, 0.0) == pytest.approx(float(-(b.K @ x)[0]), abs=1e-5)


def test_mpc_keeps_its_torque_bound_where_the_lqr_saturates(rm):
    b = _balance(rm, BalanceMPC)
    x = np.array([0.05, 0.08, 0.6, 0.4])  # pushed forward
    lqr = float(-(b.K @ x)[0])
    bound = 4.0
    assert abs(lqr) > 2 * bound
    tau = b._solve(x, bound, 0.0)
    assert b.qp.last.ok and abs(tau) <= bound + 1e-9
    plan = b.qp.last.z[:b.horizon]
    regrow = bound + 2 * b.cfg.traction_recovery * b.cfg.control_dt * np.arange(b.horizon)
    assert np.all(np.abs(plan) <= np.minimum(max(2 * b.cfg.wheel_torque_limit, bound), regrow) + 1e-6)
    # the plan catches the lean within its (soft) bound, with no slack
    lean = (b._Phi @ x + b._Gamma @ plan)[1::4]
    assert np.all(np.abs(lean) <= b.cfg.mpc_lean_max) and abs(b.qp.last.z[-1]) < 1e-6
    # the bound binds: a looser one gives a larger first move
    assert b._solve(x, 8.0, 0.0) > tau + 1.0


def test_the_lqr_acts_when_the_mpc_fails(rm, monkeypatch):
    b = _balance(rm, BalanceMPC)
    x = np.array([0.01, 0.03, 0.2, -0.1])
    monkeypatch.setattr(b.qp, "solve", lambda *a: QpResult(False, np.zeros(b.horizon + 1),
                                                           "infeasible", 0, 0.0))
    before = b.stats.fallbacks
    assert b._solve(x, 1e3, 0.0) == pytest.approx(float(-(b.K @ x)[0]))
    assert b.stats.fallbacks == before + 1
    assert b._solve(x, 0.5, 0.0) == pytest.approx(-0.5 * np.sign((b.K @ x)[0]))


def test_offset_estimate_recovers_a_pitch_torque_on_the_model(rm):
    """The linear pendulum with a constant 3 Nm pitch torque, balanced by the LQR with the
    estimator: the estimate converges and the speed error with it."""
    b = _balance(rm, BalanceController, offset_gain=0.03)
    d_true, z = 3.0, np.zeros(4)
    est = b.estimator
    for k in range(150):  # 3 s
        est.update(b.Ad, b.Bd.ravel(), b.Ed, z)
        x = np.array([0.0, z[1] - est.lean_equilibrium(b.params, 9.81), z[2], z[3]])
        u = float(-(b.K @ x)[0])
        est.applied(u)
        z = b.Ad @ z + b.Bd.ravel() * u + b.Ed * d_true
        if k == 100:
            assert est.offset == pytest.approx(d_true, rel=0.1)
    assert est.offset == pytest.approx(d_true, rel=0.02)
    assert abs(z[2]) < 0.02  # no steady speed error


def test_offset_estimate_finds_an_untold_payload_in_closed_loop():
    """1 kg at the grasp point that the WBC is not told about: within 2 s the estimate is
    within 20 % of the payload's pitch torque about the axle (m g times its lead)."""
    from wlm.sim import SimConfig, make_world
    from wlm.wbc.batched import BatchedWbc

    mass = 1.0
    with make_world(SimConfig(n_envs=1, seed=0, n_threads=1)) as world:
        world.set_payload(np.array([mass]))
        obs = world.reset()
        ctrl = BatchedWbc(1, WbcConfig.preset("offset"))
        ctrl.reset(np.arange(1), world.state())
        commands = world.nominal_commands()[None].copy()
        world.set_commands(commands)
        for _ in range(100):  # 2 s standing
            obs = world.step(ctrl.act(obs, world.state(), commands))
        state = world.state()
    wbc = ctrl.controllers[0]
    rm = wbc.rm
    kin = rm.update(state.q[0], state.v[0])
    pin.updateFramePlacements(rm.model, rm.data)
    grip = rm.data.oMf[rm.model.getFrameId(DEFAULT_SPEC.gripper_frame)].translation
    lead = float((grip - kin.axle.mean(0)) @ kin.R_yaw[:, 0])
    assert lead > 0.1
    assert wbc.balance.estimator.offset == pytest.approx(mass * 9.81 * lead, rel=0.2)
