"""Reduced-model layer: pendulum parameters from the full model, discretisation, LQR."""

import numpy as np
import pytest
import scipy.linalg as sla

from wlm.wbc.balance import (BalanceController, _dare_by_doubling, _dare_by_eigenvectors, dlqr,
                             discretise, expm_small, params_from_kinematics, pendulum_continuous,
                             solve_dare, yaw_continuous)
from wlm.wbc.config import WbcConfig
from wlm.wbc.model import RobotModel


@pytest.fixture(scope="module")
def rm():
    return RobotModel()


def _params(rm, q):
    kin = rm.update(q, np.zeros(rm.nv))
    return params_from_kinematics(kin, rm.wheel_mass, rm.wheel_spin_inertia, rm.wheel_armature,
                                  rm.wheel_radius)


def test_params_come_from_the_model(rm):
    q = rm.neutral_stance()
    p = _params(rm, q)
    assert p.body_mass == pytest.approx(rm.total_mass - rm.wheel_mass)
    assert 0.15 < p.com_height < 0.5
    assert p.pitch_inertia > 0 and p.yaw_inertia > 0
    # stretching the arm forward moves the CoM and changes the pendulum
    q2 = q.copy()
    q2[rm.arm_q[1]], q2[rm.arm_q[2]] = -0.3, 0.3
    p2 = _params(rm, q2)
    assert abs(p2.pitch_inertia - p.pitch_inertia) > 0.01
    assert abs(p2.com_height - p.com_height) > 0.005


def test_pendulum_is_open_loop_unstable(rm):
    A, _ = pendulum_continuous(_params(rm, rm.neutral_stance()), 9.81)
    assert np.max(np.linalg.eigvals(A).real) > 3.0  # the pitch pole (docs/design.md: ~8.8 rad/s)


def test_small_solvers_match_scipy():
    rng = np.random.default_rng(0)
    for _ in range(5):
        A = rng.normal(size=(4, 4))
        B = rng.normal(size=(4, 1))
        Q, R = np.diag(rng.uniform(0.1, 2, 4)), np.array([[rng.uniform(0.05, 2)]])
        P = sla.solve_discrete_are(A, B, Q, R)
        assert np.allclose(solve_dare(A, B, Q, R), P, rtol=1e-8, atol=1e-8)
        # both of its methods, each on its own
        assert np.allclose(_dare_by_eigenvectors(A, B, Q, R), P, rtol=1e-8, atol=1e-8)
        assert np.allclose(_dare_by_doubling(A, B, Q, R, 1e-10, 60), P, rtol=1e-8, atol=1e-8)
        assert np.allclose(expm_small(A), sla.expm(A), rtol=1e-10, atol=1e-10)


def test_riccati_of_a_singular_or_marginal_system():
    # a singular A has no symplectic matrix: the doubling answers; the yaw loop's double
    # integrator has its open-loop poles on the unit circle
    A = np.diag([0.0, 1.2, 0.5])
    B = np.array([[1.0], [1.0], [0.0]])
    Q, R = np.eye(3), np.array([[0.5]])
    assert _dare_by_eigenvectors(A, B, Q, R) is None
    assert np.allclose(solve_dare(A, B, Q, R), sla.solve_discrete_are(A, B, Q, R), rtol=1e-8)
    dt = 0.02
    A, B = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[0.5 * dt * dt], [dt]])
    Q, R = np.diag([10.0, 5.0]), np.array([[0.1]])
    assert np.allclose(solve_dare(A, B, Q, R), sla.solve_discrete_are(A, B, Q, R), rtol=1e-8)


@pytest.mark.parametrize("arm", [(None, None), (-0.3, 0.3), (-2.9, 0.2)])
def test_lqr_closed_loop_eigenvalues_inside_unit_circle(rm, arm):
    cfg = WbcConfig()
    q = rm.neutral_stance()
    if arm[0] is not None:
        q[rm.arm_q[1]], q[rm.arm_q[2]] = arm
    bal = BalanceController(cfg, rm.wheel_mass, rm.wheel_spin_inertia, rm.wheel_armature,
                            rm.wheel_radius)
    bal.relinearize(_params(rm, q))
    assert np.max(np.abs(bal.closed_loop_eigenvalues())) < 1.0
    Ay, By = yaw_continuous(bal.params)
    Ayd, Byd = discretise(Ay, By, cfg.control_dt)
    assert np.max(np.abs(np.linalg.eigvals(Ayd - Byd @ bal.K_yaw))) < 1.0
    # gains push the wheels forwards under a forward lean
    assert bal.K[0, 1] < 0


def test_heavier_pendulum_gets_new_gains(rm):
    cfg = WbcConfig()
    p = _params(rm, rm.neutral_stance())
    A, B = pendulum_continuous(p, cfg.gravity)
    K1 = dlqr(*discretise(A, B, cfg.control_dt), np.diag(cfg.lqr_q), np.array([[cfg.lqr_r]]))
    from dataclasses import replace
    heavy = replace(p, body_mass=p.body_mass + 1.5, com_height=p.com_height + 0.05)
    A2, B2 = pendulum_continuous(heavy, cfg.gravity)
    K2 = dlqr(*discretise(A2, B2, cfg.control_dt), np.diag(cfg.lqr_q), np.array([[cfg.lqr_r]]))
    assert abs(K2[0, 1]) > abs(K1[0, 1])
