"""Whole-body QP: task-space inverse dynamics of the full floating-base model (proxsuite).

Decision z = (vdot [nv], f [6]); f are the wheel ground forces in the yaw frame [N]. The wheel
joint torques are fixed to the balance layer's output (equality rows of the dynamics), so the QP
finds the leg torques that hold height, roll and leg posture *given* the wheel torque and its
ground reaction, within leg torque limits, leg joint position/speed limits, arm torque limits and
a lateral friction pyramid. Arm and finger joints get a zero-acceleration task: their torque
solution is the feed-forward (gravity and base-coupling) the arm position targets add.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .config import WbcConfig
from .model import LWA, Kinematics, RobotModel
from .qp import DenseQP, QpResult
from .tasks import (BaseHeightTask, BaseRollTask, ContactLateralTask, DynamicsTerms, FloatingBaseDynamics,
                    FrictionPyramid, JointLimit, JointPostureTask, JointTorqueLimit,
                    Regularization, RollingContact)


@dataclass
class WholeBodyOutput:
    ok: bool
    leg_torque: np.ndarray  # [4] l_hip, l_knee, r_hip, r_knee [Nm]
    arm_torque: np.ndarray  # [6] feed-forward arm torques [Nm]
    forces: np.ndarray  # [2, 3] wheel ground forces, yaw frame [N]
    vdot: np.ndarray  # [nv]
    qp: QpResult


class WholeBodyQP:
    """Builds and solves the inverse-dynamics QP each control step (solver kept and warm-started)."""

    def __init__(self, cfg: WbcConfig, rm: RobotModel):
        self.cfg, self.rm = cfg, rm
        nv = rm.nv
        self.height = BaseHeightTask(cfg.height_weight, cfg.height_kp, cfg.height_kd)
        self.roll = BaseRollTask(cfg.roll_weight, cfg.roll_kp, cfg.roll_kd)
        self.legs = JointPostureTask("leg_posture", cfg.leg_weight, rm.leg_v, rm.leg_q,
                                     cfg.leg_kp, cfg.leg_kd)
        self.arm = JointPostureTask("arm_hold", cfg.arm_accel_weight,
                                    np.r_[rm.arm_v, rm.finger_v], np.r_[rm.arm_q, rm.finger_q],
                                    0.0, 0.0)
        self.lateral = ContactLateralTask(cfg.contact_lateral_weight)
        self.tasks = [self.height, self.roll, self.legs, self.arm, self.lateral]
        self.reg = Regularization(cfg.accel_reg, cfg.force_reg)
        self.base_dyn = FloatingBaseDynamics(np.arange(6))
        self.wheel_dyn = FloatingBaseDynamics(rm.wheel_v)
        self.contact = RollingContact()
        self.leg_torque = JointTorqueLimit(rm.leg_v, rm.leg_effort - cfg.torque_margin)
        self.arm_torque = JointTorqueLimit(rm.arm_v, rm.arm_effort)
        self.leg_limits = JointLimit(rm.leg_v, rm.leg_q, rm.leg_q_lo, rm.leg_q_hi,
                                     rm.leg_velocity, cfg.control_dt, cfg.joint_limit_margin)
        self.friction = FrictionPyramid(cfg.friction, cfg.normal_force_min)
        self.equalities = [self.base_dyn, self.wheel_dyn, self.contact]
        self.inequalities = [self.leg_torque, self.arm_torque, self.leg_limits, self.friction]
        self.nz = nv + 6
        # every equality and inequality declares its rows (n_rows); the QP is sized from them,
        # and each fills its own rows of matrices kept from step to step (one per world)
        self._eq_rows = self._row_slices(self.equalities)
        self._in_rows = self._row_slices(self.inequalities)
        self._task_rows = self._row_slices(self.tasks)
        self._H_reg = np.diag(self.reg.diag(nv))
        self._w_task = np.concatenate([np.full(task.n_rows, task.weight) for task in self.tasks])
        self._leg_torque_rows = self._in_rows[self.inequalities.index(self.leg_torque)]
        self._arm_torque_rows = self._in_rows[self.inequalities.index(self.arm_torque)]
        self._buffers: tuple | None = None  # kept matrices, for the largest batch so far
        # M is symmetric; Pinocchio fills its upper triangle
        self._lower = np.tril_indices(nv, -1)
        r = rm.wheel_radius
        self._ground_point = np.hstack([np.eye(3), [[0.0, -r, 0.0], [r, 0.0, 0.0], [0.0] * 3]])
        self.solver = DenseQP(self.nz, self._eq_rows[-1].stop, self._in_rows[-1].stop,
                              cfg.qp_max_iter, cfg.qp_eps_abs, cfg.qp_time_limit,
                              cfg.qp_warm_start)

    @staticmethod
    def _row_slices(limits) -> list[slice]:
        out, start = [], 0
        for c in limits:
            out.append(slice(start, start + c.n_rows))
            start += c.n_rows
        return out

    def _kept(self, B: int) -> tuple:
        """The kept task, equality and inequality matrices of a batch of B worlds (the first B
        of those of the largest batch so far: a batch shrinks where worlds fall out of it)."""
        if self._buffers is None or len(self._buffers[0]) < B:
            n_task, n_eq = self._task_rows[-1].stop, self._eq_rows[-1].stop
            n_in = self._in_rows[-1].stop
            self._buffers = (np.zeros((B, n_task, self.nz)), np.zeros((B, n_task)),
                             np.zeros((B, n_eq, self.nz)), np.zeros((B, n_eq)),
                             np.zeros((B, n_in, self.nz)), np.zeros((B, n_in)),
                             np.zeros((B, n_in)))
        return tuple(a[:B] for a in self._buffers)

    # ---- model terms -------------------------------------------------------------------------
    def terms(self, q: np.ndarray, v: np.ndarray, kin: Kinematics) -> DynamicsTerms:
        """Dynamics and contact terms from `rm.data` (filled by `RobotModel.update`)."""
        return self.terms_batch([self.rm], q[None], v[None], kin.R_yaw[None], kin.R[None],
                                np.array([kin.base_height]), np.array([kin.height_rate]),
                                np.array([kin.roll]), np.array([kin.roll_rate])).world(0)

    def terms_batch(self, models: list[RobotModel], q, v, R_yaw, R, base_height, height_rate,
                    roll, roll_rate) -> DynamicsTerms:
        """The terms of a batch of worlds, each from its model's data (filled by its
        `RobotModel.update`); q [B, nq], v [B, nv], R_yaw and R [B, 3, 3], the rest [B]."""
        rm, B = self.rm, len(models)
        nv = rm.nv
        D = np.empty((B, nv, self.nz))  # [M, -Jc^T], M's lower triangle from its upper
        M = D[:, :, :nv]
        nle = np.empty((B, nv))
        J = np.empty((B, 2, 6, nv))  # wheel joints, LOCAL_WORLD_ALIGNED
        acc = np.empty((B, 2, 6))  # their classical accelerations (angular part: spatial)
        for i, model in enumerate(models):
            m, d = model.model, model.data
            M[i] = d.M
            nle[i] = d.nle
            for k, jid in enumerate(rm.wheel_joint_ids):
                J[i, k] = pin.getJointJacobian(m, d, jid, LWA)
                acc[i, k] = pin.getClassicalAcceleration(m, d, jid, LWA).vector
        li, lj = self._lower
        M[:, li, lj] = M[:, lj, li]
        h = nle + rm.damping * v
        # a wheel's ground point moves as its axle plus omega x (0, 0, -r) (world), i.e.
        # (I | r S) (v_axle, omega) with S omega = (-w_y, w_x, 0); rows in the yaw frame
        P = np.swapaxes(R_yaw, -1, -2) @ self._ground_point  # [B, 3, 6]
        Jc = (P[:, None] @ J).reshape(B, 6, nv)
        drift = (P[:, None] @ acc[..., None]).reshape(B, 6)
        D[:, :, nv:] = -np.swapaxes(Jc, -1, -2)
        return DynamicsTerms(nv, M, h, Jc, drift, q, v, R, R_yaw, base_height, height_rate,
                             roll, roll_rate, D)

    # ---- solve ---------------------------------------------------------------------------------
    def solve(self, t: DynamicsTerms, kin: Kinematics, wheel_torque: np.ndarray,
              leg_target: np.ndarray, height: float | None = None) -> WholeBodyOutput:
        """`height` [m] the base height target (None: cfg.base_height)."""
        height = self.cfg.base_height if height is None else height
        return self.solve_batch([self.solver], t.as_batch(), np.asarray(wheel_torque)[None],
                                np.asarray(leg_target)[None], np.array([height]))[0]

    def solve_batch(self, solvers: list[DenseQP], t: DynamicsTerms, wheel_torque: np.ndarray,
                    leg_target: np.ndarray, height: np.ndarray) -> list[WholeBodyOutput]:
        """One QP per world of a batch (terms with a leading world axis), each solved by its
        own kept solver; wheel_torque [B, 2], leg_target [B, 4], height [B] [m]. The tasks keep
        the batch's errors (`Task.errors`)."""
        B = len(solvers)
        self.height.set_target(height)
        self.legs.set_target(leg_target)
        self.arm.set_target(t.q[:, self.arm.q_idx])  # with kp = 0: zero relative acceleration
        self.wheel_dyn.set_torque(wheel_torque)
        A, b, Aeq, beq, C, lo, hi = self._kept(B)
        for task, rows in zip(self.tasks, self._task_rows):
            task.fill(A[:, rows], b[:, rows], t)
        wA = self._w_task[:, None] * A
        wAT = np.swapaxes(wA, 1, 2)
        H = self._H_reg + wAT @ A
        g = -(wAT @ b[..., None])[..., 0]
        for c, rows in zip(self.equalities, self._eq_rows):
            c.fill(Aeq[:, rows], beq[:, rows], t)
        for c, rows in zip(self.inequalities, self._in_rows):
            c.fill(C[:, rows], lo[:, rows], hi[:, rows], t)
        results = [s.solve(H[i], g[i], Aeq[i], beq[i], C[i], lo[i], hi[i])
                   for i, s in enumerate(solvers)]
        z = np.stack([res.z for res in results])
        nv = t.nv
        # the torque-limit rows are tau - h: M vdot - Jc^T f on those joints
        zc = z[..., None]
        tau_leg = (C[:, self._leg_torque_rows] @ zc)[..., 0] + t.h[:, self.rm.leg_v]
        tau_arm = (C[:, self._arm_torque_rows] @ zc)[..., 0] + t.h[:, self.rm.arm_v]
        finite = np.isfinite(tau_leg).all(axis=1) & np.isfinite(tau_arm).all(axis=1)
        return [WholeBodyOutput(res.ok and bool(finite[i]), tau_leg[i], tau_arm[i],
                                z[i, nv:].reshape(2, 3), z[i, :nv], res)
                for i, res in enumerate(results)]
