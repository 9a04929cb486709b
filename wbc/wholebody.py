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
        # and each fills its own rows of matrices kept from step to step
        self._eq_rows = self._row_slices(self.equalities)
        self._in_rows = self._row_slices(self.inequalities)
        n_eq, n_in = self._eq_rows[-1].stop, self._in_rows[-1].stop
        self._Aeq, self._beq = np.zeros((n_eq, self.nz)), np.zeros(n_eq)
        self._C, self._lo, self._hi = np.zeros((n_in, self.nz)), np.zeros(n_in), np.zeros(n_in)
        self._H_reg = np.diag(self.reg.diag(nv))
        self._task_rows = self._row_slices(self.tasks)
        n_task = self._task_rows[-1].stop
        self._A_task, self._b_task = np.zeros((n_task, self.nz)), np.zeros(n_task)
        self._w_task = np.concatenate([np.full(task.n_rows, task.weight) for task in self.tasks])
        self._leg_torque_rows = self._in_rows[self.inequalities.index(self.leg_torque)]
        self._arm_torque_rows = self._in_rows[self.inequalities.index(self.arm_torque)]
        # M is symmetric; Pinocchio fills its upper triangle
        self._lower = np.tril_indices(nv, -1)
        r = rm.wheel_radius
        self._ground_point = np.hstack([np.eye(3), [[0.0, -r, 0.0], [r, 0.0, 0.0], [0.0] * 3]])
        self.solver = DenseQP(self.nz, n_eq, n_in, cfg.qp_max_iter, cfg.qp_eps_abs,
                              cfg.qp_time_limit, cfg.qp_warm_start)

    @staticmethod
    def _row_slices(limits) -> list[slice]:
        out, start = [], 0
        for c in limits:
            out.append(slice(start, start + c.n_rows))
            start += c.n_rows
        return out

    # ---- model terms -------------------------------------------------------------------------
    def terms(self, q: np.ndarray, v: np.ndarray, kin: Kinematics) -> DynamicsTerms:
        """Dynamics and contact terms from `rm.data` (filled by `RobotModel.update`)."""
        rm, m, d = self.rm, self.rm.model, self.rm.data
        nv = rm.nv
        D = np.empty((nv, self.nz))  # [M, -Jc^T], M's lower triangle from its upper
        M = D[:, :nv]
        M[:] = d.M
        li, lj = self._lower
        M[li, lj] = M[lj, li]
        h = d.nle + rm.damping * v
        # a wheel's ground point moves as its axle plus omega x (0, 0, -r) (world), i.e.
        # (I | r S) (v_axle, omega) with S omega = (-w_y, w_x, 0); rows in the yaw frame
        P = kin.R_yaw.T @ self._ground_point
        Jc = np.empty((6, nv))
        drift = np.empty(6)
        for k, jid in enumerate(rm.wheel_joint_ids):
            Jc[3 * k:3 * k + 3] = P @ pin.getJointJacobian(m, d, jid, LWA)
            # the classical acceleration's angular part is the spatial one
            drift[3 * k:3 * k + 3] = P @ pin.getClassicalAcceleration(m, d, jid, LWA).vector
        D[:, nv:] = -Jc.T
        return DynamicsTerms(nv, M, h, Jc, drift, q, v, kin.R, kin.R_yaw, kin.base_height,
                             kin.height_rate, kin.roll, kin.roll_rate, D)

    # ---- solve ---------------------------------------------------------------------------------
    def solve(self, t: DynamicsTerms, kin: Kinematics, wheel_torque: np.ndarray,
              leg_target: np.ndarray, height: float | None = None) -> WholeBodyOutput:
        """`height` [m] the base height target (None: cfg.base_height)."""
        cfg = self.cfg
        self.height.set_target(cfg.base_height if height is None else height)
        self.legs.set_target(leg_target)
        self.arm.set_target(t.q[self.arm.q_idx])  # with kp = 0: zero relative acceleration
        self.wheel_dyn.set_torque(wheel_torque)

        A, b = self._A_task, self._b_task
        for task, rows in zip(self.tasks, self._task_rows):
            task.fill(A[rows], b[rows], t)
        wA = self._w_task[:, None] * A
        H = self._H_reg + wA.T @ A
        g = -(wA.T @ b)
        for c, rows in zip(self.equalities, self._eq_rows):
            c.fill(self._Aeq[rows], self._beq[rows], t)
        for c, rows in zip(self.inequalities, self._in_rows):
            c.fill(self._C[rows], self._lo[rows], self._hi[rows], t)
        res = self.solver.solve(H, g, self._Aeq, self._beq, self._C, self._lo, self._hi)
        z = res.z
        vdot, f = z[:t.nv], z[t.nv:]
        # the torque-limit rows are tau - h: M vdot - Jc^T f on those joints
        tau_leg = self._C[self._leg_torque_rows] @ z + t.h[self.rm.leg_v]
        tau_arm = self._C[self._arm_torque_rows] @ z + t.h[self.rm.arm_v]
        ok = res.ok and bool(np.isfinite(tau_leg).all() and np.isfinite(tau_arm).all())
        return WholeBodyOutput(ok, tau_leg, tau_arm, f.reshape(2, 3), vdot, res)
