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

Worlds are stepped together (`WholeBodyController.compute_batch`, behind `wbc.batched.BatchedWbc`):
each layer's arithmetic runs once for the batch with a leading world axis, the Pinocchio terms
and the QP solves once per world, and every controller keeps its own world's state (references,
traction bounds, IK targets, warm starts, load estimate). Per world, the compiled work
(Pinocchio, proxsuite) is about 0.15 ms of a step; the rest is numpy's per-call cost, which a
batch pays once (docs/design.md, "The WBC's control step"). `compute` is the batch of one.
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
        """One world's step: `compute_batch` of one (which checks the values); inputs that are
        not numbers of the right sizes get the safe action here."""
        inputs = self._as_inputs(q, v, vx, wz, gripper_pos_arm, gripper_rotvec_yaw)
        if inputs is None:
            t0 = time.perf_counter()
            self.counters.invalid_input += 1
            info = StepInfo(mode="safe", reason="invalid input")
            action, _ = sanitize_action(self._safe_action(q, v), self.torque_limit,
                                        self.rm.arm_q_lo, self.rm.arm_q_hi, self.arm_ready)
            self._finish(action, info, time.perf_counter() - t0)
            return action
        q, v, vx, wz, p, R = inputs
        return WholeBodyController.compute_batch([self], q[None], v[None], vx[None], wz[None],
                                                 p[None], R[None])[0]

    def _as_inputs(self, q, v, vx, wz, p, rv):
        """(q, v, vx, wz, gripper position, gripper rotation) as float arrays of their sizes
        (the defaults where p or rv is None), or None where one is not."""
        try:
            q, v = np.asarray(q, float), np.asarray(v, float)
            if q.shape != (self.rm.nq,) or v.shape != (self.rm.nv,):
                return None
            vx, wz = np.asarray(vx, float).reshape(()), np.asarray(wz, float).reshape(())
            p = (self.default_gripper_position if p is None
                 else np.asarray(p, float).reshape(3))
            R = (self.default_gripper_rotation if rv is None
                 else pin.exp3(np.asarray(rv, float).reshape(3)))  # NaN in, NaN out
        except (TypeError, ValueError):
            return None
        return q, v, vx, wz, p, R

    @staticmethod
    def compute_batch(ctls: list["WholeBodyController"], q: np.ndarray, v: np.ndarray,
                      vx: np.ndarray, wz: np.ndarray, gripper_pos_arm: np.ndarray,
                      gripper_rot_yaw: np.ndarray) -> np.ndarray:
        """One step of a batch of worlds, each controller on its row: q [B, nq], v [B, nv],
        vx [B] [m/s], wz [B] [rad/s], gripper_pos_arm [B, 3] [m] (arm frame),
        gripper_rot_yaw [B, 3, 3] (yaw frame); returns the actions [B, 12].

        The layers run once for the batch (their arithmetic with a leading world axis), the
        Pinocchio terms and the QP solves once per world, each controller keeping its own state.
        A world whose input is not finite, or whose balance diverged, gets the safe action; an
        exception anywhere gives the safe action to every world of the step."""
        t0 = time.perf_counter()
        B = len(ctls)
        infos = [StepInfo() for _ in ctls]
        actions = np.empty((B, 12))
        quat2 = (q[:, 3:7] * q[:, 3:7]).sum(axis=1)
        valid = (np.isfinite(q).all(axis=1) & np.isfinite(v).all(axis=1) & np.isfinite(vx)
                 & np.isfinite(wz) & np.isfinite(gripper_pos_arm).all(axis=1)
                 & np.isfinite(gripper_rot_yaw.reshape(B, 9)).all(axis=1) & (quat2 > 0.25))
        for i in np.flatnonzero(~valid):
            ctls[i].counters.invalid_input += 1
            infos[i].mode, infos[i].reason = "safe", "invalid input"
            actions[i] = ctls[i]._safe_action(q[i], v[i])
        live = np.flatnonzero(valid)
        if len(live):
            try:
                actions[live] = WholeBodyController._compute_batch(
                    [ctls[i] for i in live], q[live], v[live], vx[live], wz[live],
                    gripper_pos_arm[live], gripper_rot_yaw[live], [infos[i] for i in live])
            except Exception as exc:  # never let a numerical surprise leave the controller
                for i in live:
                    ctls[i].counters.qp_failed += 1
                    infos[i].mode = "safe"
                    infos[i].reason = f"exception: {type(exc).__name__}: {exc}"
                    actions[i] = ctls[i]._safe_action(q[i], v[i])
        first = ctls[0]
        for i, ctl in enumerate(ctls):
            actions[i], changed = sanitize_action(actions[i], first.torque_limit,
                                                  first.rm.arm_q_lo, first.rm.arm_q_hi,
                                                  first.arm_ready)
            if changed and infos[i].mode == "nominal":
                ctl.counters.output_sanitised += 1
        per_world = (time.perf_counter() - t0) / B
        for i, ctl in enumerate(ctls):
            ctl._finish(actions[i], infos[i], per_world)
        return actions

    def _finish(self, action: np.ndarray, info: StepInfo, seconds: float) -> None:
        """After a step: the arm targets sent, the load estimate into the model for the next
        step, the step's diagnostics."""
        self._last_arm_action = action[6:].copy()
        if self.payload is not None:
            self.payload.applied(action[6:])
            self.rm.set_payload(self.payload.mass)
        info.compute_time = seconds
        self.compute_times.append(seconds)
        self.info = info

    @staticmethod
    def _compute_batch(ctls, q, v, vx, wz, p_target, R_target, infos) -> np.ndarray:
        """Worlds with valid inputs: kinematics, then the safe action where the balance
        diverged and the nominal layers for the rest."""
        cfg = ctls[0].cfg
        B = len(ctls)
        actions = np.empty((B, 12))
        q = q.copy()
        q[:, 3:7] /= np.sqrt((q[:, 3:7] * q[:, 3:7]).sum(axis=1))[:, None]
        kin = RobotModel.update_batch([c.rm for c in ctls], q, v)
        diverged = ((np.abs(kin.lean) > cfg.lean_max) | (np.abs(kin.lean_rate) > cfg.lean_rate_max)
                    | (np.abs(kin.forward_speed) > cfg.speed_max))
        for i, info in enumerate(infos):
            info.lean, info.forward_speed = float(kin.lean[i]), float(kin.forward_speed[i])
            info.yaw_rate = float(kin.yaw_rate[i])
        for i in np.flatnonzero(diverged):
            ctls[i].counters.balance_diverged += 1
            infos[i].mode, infos[i].reason = "safe", "balance diverged"
            ctls[i].balance.reset()
            actions[i] = ctls[i]._safe_action(q[i], v[i])
        keep = np.flatnonzero(~diverged)
        if len(keep) == 0:
            return actions
        if len(keep) < B:
            ctls = [ctls[i] for i in keep]
            infos = [infos[i] for i in keep]
            q, v, vx, wz = q[keep], v[keep], vx[keep], wz[keep]
            p_target, R_target, kin = p_target[keep], R_target[keep], kin.take(keep)
        actions[keep] = WholeBodyController._nominal_batch(ctls, q, v, vx, wz, p_target,
                                                           R_target, kin, infos)
        return actions

    @staticmethod
    def _nominal_batch(ctls, q, v, vx, wz, p_target, R_target, kin, infos) -> np.ndarray:
        """Balance, whole-body QP and arm IK of worlds that stand (the layers in the order of
        this module's docstring); a world whose QP failed gets the support leg torque."""
        first = ctls[0]
        cfg, rm = first.cfg, first.rm
        B = len(ctls)
        # 1. balance layer
        bal = type(first.balance).compute_batch([c.balance for c in ctls], kin, vx, wz)
        # 3. (targets first: cheap) gripper targets in the reachable workspace
        p_c = np.empty((B, 3))
        for i, ctl in enumerate(ctls):
            ctl.counters.wheel_slip += int(ctl.balance.traction.slipping.any())
            p_c[i] = ctl.workspace(p_target[i])
            if ctl.workspace.clamped != ctl.counters.target_clamped:
                ctl.counters.target_clamped = ctl.workspace.clamped
        # 2. whole-body QP
        terms = first.wbqp.terms_batch([c.rm for c in ctls], q, v, kin.R_yaw, kin.R,
                                       kin.base_height, kin.height_rate, kin.roll, kin.roll_rate)
        av = rm.arm_v
        step = cfg.height_rate_max * cfg.control_dt
        for i, ctl in enumerate(ctls):
            if ctl.payload is not None:
                jz = pin.getFrameJacobian(ctl.rm.model, ctl.rm.data, rm.grasp_frame, LWA)[2, av]
                ctl.payload.update(q[i, rm.arm_q], v[i, av], v[i], terms.M[i, av],
                                   terms.h[i, av], jz)
            if ctl.height_ref != cfg.base_height:
                ctl._set_height_ref(ctl.height_ref
                                    + np.clip(cfg.base_height - ctl.height_ref, -step, step))
        wheel = np.array([b.wheel_torque for b in bal])
        wbs = first.wbqp.solve_batch([c.wbqp.solver for c in ctls], terms, wheel,
                                     np.array([c.leg_target for c in ctls]),
                                     np.array([c.height_ref for c in ctls]))
        errors = {task.name: task.errors() for task in first.wbqp.tasks}
        tau_leg, tau_arm_ff = np.empty((B, 4)), np.zeros((B, len(av)))
        ff = np.zeros(B, dtype=bool)
        for i, (ctl, wb, info) in enumerate(zip(ctls, wbs, infos)):
            info.qp_status, info.qp_iterations = wb.qp.status, wb.qp.iterations
            info.task_errors = {name: float(err[i]) for name, err in errors.items()}
            if wb.ok:
                # gravity in full; the rest (base coupling, inertia) only up to a bound: a push
                # or a late state swings it, and the arm's targets with it
                tau_leg[i], tau_arm_ff[i], ff[i] = wb.leg_torque, wb.arm_torque, True
            else:
                if wb.qp.status in ("max_iter", "timeout"):
                    ctl.counters.qp_timeout += 1
                else:
                    ctl.counters.qp_failed += 1
                info.mode, info.reason = "qp_fallback", f"whole-body QP: {wb.qp.status}"
                tau_leg[i] = ctl._support_leg_torque(q[i], v[i], terms.world(i))
        g = np.array([c.rm.data.g[av] for c in ctls])
        d = cfg.arm_feedforward_dynamic_max
        tau_arm_ff = g + np.minimum(np.maximum(tau_arm_ff - g, -d), d)
        # 3. arm IK -> position targets (+ feed-forward against the PD's sag)
        if type(first.ik) is ArmIK:
            ik_ok = ArmIK.step_batch([c.ik for c in ctls], q, kin.R_yaw, kin.p_base, p_c,
                                     R_target)
        else:  # an IK of its own (placo's), world by world
            ik_ok = [c.ik.step(q[i], kin.world(i), p_c[i], R_target[i])
                     for i, c in enumerate(ctls)]
        arm = np.empty((B, len(av)))
        for i, (ctl, info) in enumerate(zip(ctls, infos)):
            if not ik_ok[i]:
                ctl.counters.ik_failed += 1
            e = ctl.ik.position_error
            info.gripper_error = math.sqrt(float(e @ e))
            arm[i] = ctl.ik.q_target
        if cfg.arm_feedforward:
            ff_max = cfg.arm_feedforward_max
            arm[ff] += np.minimum(np.maximum(tau_arm_ff[ff] / first.arm_pd_kp, -ff_max), ff_max)
        return np.concatenate((tau_leg, wheel, arm), axis=1)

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
