"""`WholeBodyController`: state (Pinocchio convention) + commands -> the 12-d action.

Layers, top to bottom, each step (50 Hz):
1. balance (`wbc.balance`): wheel-inverted-pendulum LQR from the full model's current mass, CoM
   height and inertia -> sagittal wheel torque; yaw-rate LQR -> differential wheel torque; each
   wheel's torque within a bound that backs off while it slips (`wbc.traction`);
2. whole-body QP (`wbc.wholebody`): inverse dynamics with the wheel torques fixed -> leg torques
   for base height, roll and leg posture, plus the arm's feed-forward torque;
3. arm IK QP (`wbc.arm_ik`): gripper position/orientation in the arm frame -> arm joint targets,
   kept clear of the chassis (`wbc.clearance`), offset by tau_ff / kp of the sim's arm PD so the
   arm does not sag (tau_ff: gravity, plus the rest of the QP's arm torque up to
   `cfg.arm_feedforward_dynamic_max`);
4. faults (`wbc.fallback`): counted, safe damped action, output sanitised;
5. load (`wbc.payload`): the mass in the gripper from the arm servos' effort, carried in the
   Pinocchio model from the next step on (centre of mass, inertia, gravity, feed-forward).

Action (sim/layout.py): [l_hip, l_knee, r_hip, r_knee, l_wheel, r_wheel] torques [Nm], then
arm_j1..arm_j6 position targets [rad].
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .arm_ik import ArmIK
from .arm_ik_placo import PlacoArmIK
from .balance import BalanceController
from .config import WbcConfig
from .fallback import (FaultCounters, damped_wheel_torque, safe_leg_torque, sanitize_action)
from .model import LWA, RobotModel
from .payload import PayloadEstimator
from .wholebody import WholeBodyQP
from .workspace import WorkspaceClamp


@dataclass
class StepInfo:
    """Diagnostics of the last `compute` call."""

    mode: str = "nominal"  # "nominal", "qp_fallback", "safe"
    reason: str = ""
    lean: float = 0.0  # [rad]
    forward_speed: float = 0.0  # [m/s]
    yaw_rate: float = 0.0  # [rad/s]
    gripper_error: float = 0.0  # [m] IK's model-predicted error at the new targets
    qp_status: str = ""
    qp_iterations: int = 0
    # the whole-body QP's soft tasks: error each was asked to remove (base height [m], roll
    # [rad], leg posture norm [rad], ...), by task name
    task_errors: dict = field(default_factory=dict)
    compute_time: float = 0.0  # [s]


class WholeBodyController:
    """Balancing, driving and reaching controller for the arm-equipped wheel-legged robot.

    compute(q, v, vx, wz, gripper_pos_arm, gripper_rotvec_yaw=None) -> action [12]

    q [nq], v [nv]: Pinocchio state (free flyer, quaternion x y z w, base velocities in the body
    frame). vx [m/s] forward speed, wz [rad/s] yaw rate, gripper_pos_arm [3] [m] in the arm frame,
    gripper_rotvec_yaw [3] [rad] target orientation of the grasp frame in the yaw frame (rotation
    vector; None: the ready pose's orientation).
    """

    def __init__(self, cfg: WbcConfig | None = None, model: RobotModel | None = None):
        self.cfg = cfg or WbcConfig()
        self.rm = model or RobotModel()
        rm, cfg = self.rm, self.cfg
        q0 = rm.neutral_stance()
        self.q_nominal = q0
        self.leg_nominal = q0[rm.leg_q].copy()
        self.arm_ready = q0[rm.arm_q].copy()
        balance = BalanceController
        if cfg.balance == "mpc":  # casadi is imported only for it (a tenth of a second)
            from .balance_mpc import BalanceMPC as balance
        self.balance = balance(cfg, rm.wheel_mass, rm.wheel_spin_inertia, rm.wheel_armature,
                               rm.wheel_radius)
        self.wbqp = WholeBodyQP(cfg, rm)
        self.ik = (PlacoArmIK if cfg.ik_solver == "placo" else ArmIK)(cfg, rm, self.arm_ready)
        self.workspace = WorkspaceClamp(cfg)
        self.counters = FaultCounters()
        self.info = StepInfo()
        self.compute_times: deque[float] = deque(maxlen=100_000)
        self.torque_limit = np.r_[rm.leg_effort, np.full(2, cfg.wheel_torque_limit)]
        self.arm_pd_kp = np.asarray(cfg.arm_pd_kp, dtype=float)
        # default grasp orientation: the ready pose's, level base
        kin0 = rm.update(q0, np.zeros(rm.nv))
        pin.updateFramePlacements(rm.model, rm.data)
        _, R0 = rm.gripper_in_arm_frame(kin0)
        self.default_gripper_rotation = R0.copy()
        self.default_gripper_position = rm.gripper_in_arm_frame(kin0)[0].copy()
        self.leg_stance = rm.leg_posture_for_height(cfg.base_height, self.leg_nominal)
        self.leg_target = self.leg_stance.copy()  # follows height_ref
        self.height_ref = cfg.base_height  # [m] moves to cfg.base_height at cfg.height_rate_max
        self.balance.maybe_relinearize(kin0)
        self._last_arm_action = self.arm_ready.copy()
        self.payload = (PayloadEstimator(cfg, rm.arm_effort) if cfg.payload_gain > 0 else None)

    def target_stance(self) -> np.ndarray:
        """The configuration the controller stands in: level, at `cfg.base_height` on its
        leg posture for it, arm at the ready pose."""
        q = self.rm.neutral_stance(self.cfg.base_height)
        q[self.rm.leg_q] = self.leg_stance
        return q

    # ---- lifecycle ---------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None) -> None:
        """Reset internal references (integrators, IK target, traction bound) for a new episode."""
        self.balance.reset()
        if self.payload is not None:
            self.payload.reset()
            self.rm.set_payload(0.0)
        q_arm = None
        self._set_height_ref(self.cfg.base_height)
        if q is not None and np.all(np.isfinite(q)) and len(q) == self.rm.nq:
            q_arm = np.clip(np.asarray(q)[self.rm.arm_q], self.rm.arm_q_lo, self.rm.arm_q_hi)
            # from the height it stands at: a crouch in one step slipped the wheels on ice
            height = self.rm.base_height_of(np.asarray(q, float))
            if np.isfinite(height):
                self._set_height_ref(height)
        self.ik.reset(q_arm)
        self.wbqp.solver.reset()
        self._last_arm_action = self.ik.q_target.copy()

    def follow_arm(self, q: np.ndarray) -> None:
        """Take the measured arm configuration of `q` as the IK's reference (its next step starts
        there), keeping every other internal state: for labelling states that another controller
        drove, where the IK's own previous target is a state the observation does not show."""
        if self.payload is not None:
            self.payload.forget()
        if np.all(np.isfinite(q)) and len(q) == self.rm.nq:
            self.ik.q_target = np.clip(np.asarray(q)[self.rm.arm_q], self.rm.arm_q_lo,
                                       self.rm.arm_q_hi)

    def reset_counters(self) -> None:
        self.counters = FaultCounters()

    # ---- main entry ----------------------------------------------------------------------------
    def compute(self, q: np.ndarray, v: np.ndarray, vx: float = 0.0, wz: float = 0.0,
                gripper_pos_arm: np.ndarray | None = None,
                gripper_rotvec_yaw: np.ndarray | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        info = StepInfo()
        try:
            action = self._compute(q, v, vx, wz, gripper_pos_arm, gripper_rotvec_yaw, info)
        except Exception as exc:  # never let a numerical surprise leave the controller
            self.counters.qp_failed += 1
            info.mode, info.reason = "safe", f"exception: {type(exc).__name__}: {exc}"
            action = self._safe_action(q, v)
        action, changed = sanitize_action(action, self.torque_limit, self.rm.arm_q_lo,
                                          self.rm.arm_q_hi, self.arm_ready)
        if changed and info.mode == "nominal":
            self.counters.output_sanitised += 1
        self._last_arm_action = action[6:].copy()
        if self.payload is not None:  # the estimate into the model for the next step
            self.payload.applied(action[6:])
            self.rm.set_payload(self.payload.mass)
        info.compute_time = time.perf_counter() - t0
        self.compute_times.append(info.compute_time)
        self.info = info
        return action

    def _valid(self, q, v, vx, wz, p, rv) -> bool:
        def vector(x, n):
            return type(x) is np.ndarray and x.shape == (n,)

        if (vector(q, self.rm.nq) and vector(v, self.rm.nv) and (p is None or vector(p, 3))
                and (rv is None or vector(rv, 3))):
            # the usual call, arrays of the right sizes: finite, and a usable quaternion
            try:
                scalars = math.isfinite(float(vx)) and math.isfinite(float(wz))
            except (TypeError, ValueError):
                return False
            return (scalars and bool(np.isfinite(q).all() and np.isfinite(v).all())
                    and (p is None or bool(np.isfinite(p).all()))
                    and (rv is None or bool(np.isfinite(rv).all()))
                    and float(q[3:7] @ q[3:7]) > 0.25)
        try:
            q, v = np.asarray(q, float), np.asarray(v, float)
            if q.shape != (self.rm.nq,) or v.shape != (self.rm.nv,):
                return False
            vals = [q, v, np.atleast_1d(np.asarray(vx, float)), np.atleast_1d(np.asarray(wz, float))]
            if p is not None:
                vals.append(np.asarray(p, float).reshape(3))
            if rv is not None:
                vals.append(np.asarray(rv, float).reshape(3))
        except (TypeError, ValueError):
            return False
        return all(np.all(np.isfinite(x)) for x in vals) and np.linalg.norm(q[3:7]) > 0.5

    def _compute(self, q, v, vx, wz, p_target, rv_target, info: StepInfo) -> np.ndarray:
        cfg, rm = self.cfg, self.rm
        if not self._valid(q, v, vx, wz, p_target, rv_target):
            self.counters.invalid_input += 1
            info.mode, info.reason = "safe", "invalid input"
            return self._safe_action(q, v)
        q = np.asarray(q, float).copy()
        v = np.asarray(v, float)
        q[3:7] /= math.sqrt(float(q[3:7] @ q[3:7]))
        kin = rm.update(q, v)
        info.lean, info.forward_speed, info.yaw_rate = kin.lean, kin.forward_speed, kin.yaw_rate
        if (abs(kin.lean) > cfg.lean_max or abs(kin.lean_rate) > cfg.lean_rate_max
                or abs(kin.forward_speed) > cfg.speed_max):
            self.counters.balance_diverged += 1
            info.mode, info.reason = "safe", "balance diverged"
            self.balance.reset()
            return self._safe_action(q, v)

        # 1. balance layer
        bal = self.balance.compute(kin, float(vx), float(wz))
        self.counters.wheel_slip += int(self.balance.traction.slipping.any())
        # 3. (targets first: cheap) gripper target in the reachable workspace
        p_t = self.default_gripper_position if p_target is None else np.asarray(p_target, float)
        p_c = self.workspace(p_t)
        if self.workspace.clamped != self.counters.target_clamped:
            self.counters.target_clamped = self.workspace.clamped
        R_t = (self.default_gripper_rotation if rv_target is None
               else pin.exp3(np.asarray(rv_target, float)))
        # 2. whole-body QP
        terms = self.wbqp.terms(q, v, kin)
        if self.payload is not None:
            av = rm.arm_v
            jz = pin.getFrameJacobian(rm.model, rm.data, rm.grasp_frame, LWA)[2, av]
            self.payload.update(q[rm.arm_q], v[av], v, terms.M[av], terms.h[av], jz)
        step = cfg.height_rate_max * cfg.control_dt
        if self.height_ref != cfg.base_height:
            self._set_height_ref(self.height_ref
                                 + np.clip(cfg.base_height - self.height_ref, -step, step))
        wb = self.wbqp.solve(terms, kin, bal.wheel_torque, self.leg_target, self.height_ref)
        info.qp_status, info.qp_iterations = wb.qp.status, wb.qp.iterations
        info.task_errors = {task.name: task.error() for task in self.wbqp.tasks}
        if wb.ok:
            tau_leg, tau_arm_ff = wb.leg_torque, wb.arm_torque
            # gravity in full; the rest (base coupling, inertia) only up to a bound: a push or
            # a late state swings it, and the arm's targets with it
            g = rm.data.g[rm.arm_v]
            d = cfg.arm_feedforward_dynamic_max
            tau_arm_ff = g + np.minimum(np.maximum(tau_arm_ff - g, -d), d)
        else:
            if wb.qp.status in ("max_iter", "timeout"):
                self.counters.qp_timeout += 1
            else:
                self.counters.qp_failed += 1
            info.mode, info.reason = "qp_fallback", f"whole-body QP: {wb.qp.status}"
            tau_leg = self._support_leg_torque(q, v, terms)
            tau_arm_ff = None
        # 3. arm IK -> position targets (+ feed-forward against the PD's sag)
        if not self.ik.step(q, kin, p_c, R_t):
            self.counters.ik_failed += 1
        e = self.ik.position_error
        info.gripper_error = math.sqrt(float(e @ e))
        arm = self.ik.q_target.copy()
        if cfg.arm_feedforward and tau_arm_ff is not None:
            ff_max = cfg.arm_feedforward_max
            arm += np.minimum(np.maximum(tau_arm_ff / self.arm_pd_kp, -ff_max), ff_max)
        return np.concatenate((tau_leg, bal.wheel_torque, arm))

    def _set_height_ref(self, height: float) -> None:
        self.height_ref = float(height)
        self.leg_target = (self.leg_stance.copy() if height == self.cfg.base_height else
                           self.rm.leg_posture_for_height(height, self.leg_nominal))

    # ---- fallbacks -------------------------------------------------------------------------------
    def _support_leg_torque(self, q, v, terms) -> np.ndarray:
        """Static wheel-load torque (equal load, J_c^T f) plus the safe leg PD."""
        rm = self.rm
        support = None
        if terms is not None and np.all(np.isfinite(terms.Jc)):
            f = np.zeros(6)
            f[2] = f[5] = 0.5 * rm.total_mass * self.cfg.gravity
            lv = rm.leg_v
            support = terms.h[lv] - terms.Jc[:, lv].T @ f
        return safe_leg_torque(self.cfg, q[rm.leg_q], v[rm.leg_v], self.leg_target, support)

    def _safe_action(self, q, v) -> np.ndarray:
        """Safe damped action from whatever part of the state is usable."""
        rm, cfg = self.rm, self.cfg
        try:
            q = np.asarray(q, float).reshape(rm.nq)
            v = np.asarray(v, float).reshape(rm.nv)
            q_leg, qd_leg, w = q[rm.leg_q], v[rm.leg_v], v[rm.wheel_v]
        except (TypeError, ValueError):
            q_leg, qd_leg, w = self.leg_nominal, np.zeros(4), np.zeros(2)
        tau_leg = safe_leg_torque(cfg, q_leg, qd_leg, self.leg_nominal)
        tau_wheel = damped_wheel_torque(cfg, w)
        arm = self._last_arm_action.copy()
        return np.r_[tau_leg, tau_wheel, arm]

    # ---- timing ------------------------------------------------------------------------------------
    def timing_summary(self) -> dict:
        t = np.asarray(self.compute_times)
        if t.size == 0:
            return {"n": 0}
        return {"n": int(t.size), "median_ms": float(np.median(t) * 1e3),
                "p99_ms": float(np.percentile(t, 99) * 1e3), "max_ms": float(t.max() * 1e3)}
