"""Whole-body QP and arm IK: limits respected, contacts hold, workspace clamp."""

import warnings

import numpy as np
import pytest

from wlm.wbc.controller import WholeBodyController


@pytest.fixture(scope="module")
def ctl():
    return WholeBodyController()


def _random_states(ctl, n, seed=0, scale=1.0):
    rm = ctl.rm
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rm.neutral_stance()
        q[rm.leg_q] += rng.normal(0, 0.1 * scale, 4)
        q[rm.arm_q] += rng.normal(0, 0.3 * scale, 6)
        q[rm.arm_q] = np.clip(q[rm.arm_q], rm.arm_q_lo, rm.arm_q_hi)
        pitch = rng.normal(0, 0.05 * scale)
        q[3:7] = [0.0, np.sin(pitch / 2), 0.0, np.cos(pitch / 2)]
        v = rng.normal(0, 0.5 * scale, rm.nv)
        yield q, v


def _solve(ctl, q, v, wheel):
    kin = ctl.rm.update(q, v)
    t = ctl.wbqp.terms(q, v, kin)
    return t, ctl.wbqp.solve(t, kin, wheel, ctl.leg_target)


def test_qp_respects_torque_and_joint_limits(ctl):
    rm, cfg = ctl.rm, ctl.cfg
    dt = cfg.control_dt
    n_ok = 0
    for k, (q, v) in enumerate(_random_states(ctl, 40, scale=2.0)):
        wheel = np.array([5.0, -5.0]) if k % 2 else np.array([-5.0, -5.0])
        t, out = _solve(ctl, q, v, wheel)
        if not out.ok:
            continue
        n_ok += 1
        assert np.all(np.abs(out.leg_torque) <= rm.leg_effort - cfg.torque_margin + 1e-5)
        assert np.all(np.abs(out.arm_torque) <= rm.arm_effort + 1e-5)
        a = out.vdot[rm.leg_v]
        q_leg, v_leg = q[rm.leg_q], v[rm.leg_v]
        q_next = q_leg + v_leg * dt + 0.5 * a * dt**2
        inside = (q_leg > rm.leg_q_lo + cfg.joint_limit_margin) & (
            q_leg < rm.leg_q_hi - cfg.joint_limit_margin)
        assert np.all(q_next[inside] >= rm.leg_q_lo[inside] + cfg.joint_limit_margin - 1e-6)
        assert np.all(q_next[inside] <= rm.leg_q_hi[inside] - cfg.joint_limit_margin + 1e-6)
        # the wheel torques are the balance layer's, exactly
        tau_w = t.M[rm.wheel_v] @ out.vdot + t.h[rm.wheel_v] - t.Jc[:, rm.wheel_v].T @ out.forces.ravel()
        assert np.allclose(tau_w, wheel, atol=1e-3)
    assert n_ok >= 30


def test_leg_joint_near_limit_is_held_back(ctl):
    rm, cfg = ctl.rm, ctl.cfg
    q = rm.neutral_stance()
    q[rm.leg_q[1]] = rm.leg_q_hi[1] - 0.05  # l_knee near straight, moving towards the limit
    v = np.zeros(rm.nv)
    v[rm.leg_v[1]] = 2.0
    _, out = _solve(ctl, q, v, np.zeros(2))
    assert out.ok
    dt = cfg.control_dt
    q_next = q[rm.leg_q[1]] + v[rm.leg_v[1]] * dt + 0.5 * out.vdot[rm.leg_v[1]] * dt**2
    assert q_next <= rm.leg_q_hi[1] - cfg.joint_limit_margin + 1e-6


def test_rolling_contact_does_not_slip(ctl):
    """Predicted contact-point accelerations (forward, vertical, mean lateral) are zero, and the
    ground forces carry the robot's weight."""
    rm = ctl.rm
    q = ctl.target_stance()
    v = np.zeros(rm.nv)
    v[rm.wheel_v] = 5.0  # rolling forwards at 0.4 m/s
    v[0] = 5.0 * rm.wheel_radius
    t, out = _solve(ctl, q, v, np.array([1.0, 1.0]))
    assert out.ok
    acc = t.Jc @ out.vdot + t.contact_drift
    assert np.allclose(acc[[0, 2, 3, 5]], 0.0, atol=1e-4)
    assert abs(acc[1] + acc[4]) < 1e-4
    assert out.forces[:, 2].sum() == pytest.approx(rm.total_mass * 9.81, rel=0.1)


def test_arm_ik_stays_in_joint_and_speed_limits(ctl):
    rm, cfg = ctl.rm, ctl.cfg
    ctl.reset()
    q, v = rm.neutral_stance(), np.zeros(rm.nv)
    kin = rm.update(q, v)
    far = np.array([0.9, 0.5, 0.9])  # unreachable on purpose (IK alone, no clamp)
    prev = ctl.ik.q_target.copy()
    for _ in range(50):
        ctl.ik.step(q, kin, far, ctl.default_gripper_rotation)
        qt = ctl.ik.q_target
        assert np.all(qt >= rm.arm_q_lo - 1e-9) and np.all(qt <= rm.arm_q_hi + 1e-9)
        assert np.all(np.abs(qt - prev) <= rm.arm_velocity * cfg.control_dt + 1e-6)
        prev = qt.copy()
    ctl.reset()


def test_ik_converges_to_a_reachable_target(ctl):
    rm = ctl.rm
    ctl.reset()
    q, v = rm.neutral_stance(), np.zeros(rm.nv)
    kin = rm.update(q, v)
    target = np.array([0.35, 0.08, 0.05])
    for _ in range(60):
        ctl.ik.step(q, kin, target, ctl.default_gripper_rotation)
    assert np.linalg.norm(ctl.ik.position_error) < 5e-3
    ctl.reset()


def test_unreachable_target_is_clamped_with_one_warning():
    ctl = WholeBodyController()
    q, v = ctl.rm.neutral_stance(), np.zeros(ctl.rm.nv)
    with pytest.warns(RuntimeWarning, match="outside the reachable workspace"):
        a = ctl.compute(q, v, 0.0, 0.0, np.array([2.0, 0.0, 0.2]))
    assert np.all(np.isfinite(a))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second clamp must not warn again
        ctl.compute(q, v, 0.0, 0.0, np.array([0.0, 0.0, -1.0]))
    assert ctl.counters.target_clamped == 2
    p = ctl.workspace(np.array([2.0, 0.0, 0.2]))
    assert np.linalg.norm(p - ctl.workspace.shoulder) <= ctl.cfg.reach_max + 1e-9
    inside = np.array([0.25, 0.0, 0.15])
    assert np.allclose(ctl.workspace(inside), inside)


def test_step_info_reports_each_soft_tasks_error():
    """A stance 2 cm below the height target (legs more bent) reads as +0.02 m on the height
    task."""
    import numpy as np

    from wlm.wbc.controller import WholeBodyController

    ctl = WholeBodyController()
    low = ctl.cfg.base_height - 0.02
    q = ctl.rm.neutral_stance(base_height=low)
    q[ctl.rm.leg_q] = ctl.rm.leg_posture_for_height(low, q[ctl.rm.leg_q])
    kin = ctl.rm.update(q, np.zeros(ctl.rm.nv))
    ctl.compute(q, np.zeros(ctl.rm.nv))
    errors = ctl.info.task_errors
    assert set(errors) == {t.name for t in ctl.wbqp.tasks}
    assert kin.base_height == pytest.approx(ctl.cfg.base_height - 0.02, abs=2e-3)
    assert errors["base_height"] == pytest.approx(ctl.cfg.base_height - kin.base_height, abs=1e-9)
    assert errors["base_height"] == pytest.approx(0.02, abs=2e-3)
    assert abs(errors["base_roll"]) < 1e-6


def test_kept_qp_matrices_equal_each_rows_definition(ctl):
    # H and g come from one product over the tasks' rows written into a kept matrix; the
    # equality and inequality rows are written by each limit into its own block
    wb = ctl.wbqp
    for q, v in _random_states(ctl, 3, seed=4):
        t, _ = _solve(ctl, q, v, np.array([0.4, -0.2]))
        H = np.diag(wb.reg.diag(t.nv))
        g = np.zeros(t.nz)
        for task in wb.tasks:
            A, b = task.rows(t)
            H += task.weight * A.T @ A
            g -= task.weight * A.T @ b
        solver = wb.solver._qp
        # proxsuite keeps the matrices it was handed (no preconditioning on update)
        np.testing.assert_allclose(solver.model.H, H, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(solver.model.g, g, rtol=1e-12, atol=1e-9)
        Aeq = np.vstack([c.equality(t)[0] for c in wb.equalities])
        C = np.vstack([c.inequality(t)[0] for c in wb.inequalities])
        _, _, kept_Aeq, _, kept_C, _, _ = wb._kept(1)
        np.testing.assert_array_equal(kept_Aeq[0], Aeq)
        np.testing.assert_array_equal(kept_C[0], C)


def test_dynamics_rows_are_pinocchios_terms(ctl):
    import pinocchio as pin

    rm = ctl.rm
    for q, v in _random_states(ctl, 3, seed=5):
        t, _ = _solve(ctl, q, v, np.zeros(2))
        M = pin.crba(rm.model, rm.model.createData(), q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(t.M, M, atol=1e-12)
        np.testing.assert_allclose(t.D, np.hstack([M, -t.Jc.T]), atol=1e-12)
        # each wheel's ground point (axle minus r along world z): its velocity in the yaw
        # frame is Jc v
        d = rm.model.createData()
        pin.forwardKinematics(rm.model, d, q, v)
        for k, jid in enumerate(rm.wheel_joint_ids):
            vel = pin.getVelocity(rm.model, d, jid, pin.LOCAL_WORLD_ALIGNED)
            ground = vel.linear + np.cross(vel.angular, [0.0, 0.0, -rm.wheel_radius])
            np.testing.assert_allclose(t.Jc[3 * k:3 * k + 3] @ v, t.R_yaw.T @ ground,
                                       atol=1e-12)
