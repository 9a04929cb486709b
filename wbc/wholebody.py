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
        # every equality and inequality declares its rows (n_rows); the QP is sized from them
        n_eq = sum(c.n_rows for c in self.equalities)
        n_in = sum(c.n_rows for c in self.inequalities)
        self.solver = DenseQP(self.nz, n_eq, n_in, cfg.qp_max_iter, cfg.qp_eps_abs,
                              cfg.qp_time_limit, cfg.qp_warm_start)

    # ---- model terms -------------------------------------------------------------------------
    def terms(self, q: np.ndarray, v: np.ndarray, kin: Kinematics) -> DynamicsTerms:
        """Dynamics and contact terms from `rm.data` (filled by `RobotModel.update`)."""
        rm, m, d = self.rm, self.rm.model, self.rm.data
        M = np.triu(d.M) + np.triu(d.M, 1).T
        h = d.nle + rm.damping * v
        Jc = np.empty((6, rm.nv))
        drift = np.empty(6)
        r = rm.wheel_radius  # axle -> ground point is (0, 0, -r) in the world
        RyT = kin.R_yaw.T
        for k, jid in enumerate(rm.wheel_joint_ids):
            J = pin.getJointJacobian(m, d, jid, LWA)
            # v_point = v_axle + omega x (0, 0, -r) = v_axle + r (-w_y, w_x, 0)
            Jp = J[:3].copy()
            Jp[0] -= r * J[4]
            Jp[1] += r * J[3]
            a_lin = pin.getClassicalAcceleration(m, d, jid, LWA).linear
            alpha = pin.getAcceleration(m, d, jid, LWA).angular
            Jc[3 * k:3 * k + 3] = RyT @ Jp
            drift[3 * k:3 * k + 3] = RyT @ (a_lin + r * np.array([-alpha[1], alpha[0], 0.0]))
        return DynamicsTerms(rm.nv, M, h, Jc, drift, q, v, kin.R, kin.R_yaw, kin.base_height,
                             kin.height_rate, kin.roll, kin.roll_rate)

    # ---- solve ---------------------------------------------------------------------------------
    def solve(self, t: DynamicsTerms, kin: Kinematics, wheel_torque: np.ndarray,
              leg_target: np.ndarray, height: float | None = None) -> WholeBodyOutput:
        """`height` [m] the base height target (None: cfg.base_height)."""
        cfg = self.cfg
        self.height.set_target(cfg.base_height if height is None else height)
        self.legs.set_target(leg_target)
        self.arm.set_target(t.q[self.arm.q_idx])  # with kp = 0: zero relative acceleration
        self.wheel_dyn.set_torque(wheel_torque)

        H = np.diag(self.reg.diag(t))
        g = np.zeros(self.nz)
        for task in self.tasks:
            A, b = task.rows(t)
            H += task.weight * (A.T @ A)
            g -= task.weight * (A.T @ b)
        eqs = [c.equality(t) for c in self.equalities]
        Aeq = np.vstack([e[0] for e in eqs])
        beq = np.concatenate([e[1] for e in eqs])
        ins = [c.inequality(t) for c in self.inequalities]
        C = np.vstack([i[0] for i in ins])
        lo = np.concatenate([i[1] for i in ins])
        hi = np.concatenate([i[2] for i in ins])
        res = self.solver.solve(H, g, Aeq, beq, C, lo, hi)
        z = res.z
        vdot, f = z[:t.nv], z[t.nv:]
        lv, av = self.rm.leg_v, self.rm.arm_v
        tau_leg = t.M[lv] @ vdot + t.h[lv] - t.Jc[:, lv].T @ f
        tau_arm = t.M[av] @ vdot + t.h[av] - t.Jc[:, av].T @ f
        ok = res.ok and bool(np.all(np.isfinite(tau_leg)) and np.all(np.isfinite(tau_arm)))
        return WholeBodyOutput(ok, tau_leg, tau_arm, f.reshape(2, 3), vdot, res)
