"""Fault handling: event counters and the safe damped action.

Levels (see `WholeBodyController.compute`):
- the whole-body QP fails (infeasible, max iterations, timeout, non-finite): legs get a
  support-plus-PD torque (static wheel-load torque J_c^T f + PD to the posture target); the
  wheels keep the balance LQR, so the robot stays up while the QP recovers;
- the balance state diverges (lean, lean rate or speed beyond limits) or the input is invalid
  (NaN / wrong size): the *safe damped action*: leg PD to the nominal stance with damping,
  wheels damped (tau = -kd * wheel rate), arm targets held.
Whatever happens, the emitted action is finite and inside the torque and joint limits.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .config import WbcConfig


@dataclass
class FaultCounters:
    """How often each fault happened since the controller was built (or `reset_counters`)."""

    qp_failed: int = 0  # infeasible / error / non-finite whole-body QP
    qp_timeout: int = 0  # max iterations reached or slower than cfg.qp_time_limit
    ik_failed: int = 0  # arm IK QP did not solve (targets held)
    balance_diverged: int = 0
    invalid_input: int = 0  # non-finite or wrongly sized state / command
    target_clamped: int = 0  # gripper target moved into the reachable workspace
    output_sanitised: int = 0  # a non-finite or out-of-limit value had to be fixed at the end
    wheel_slip: int = 0  # steps a wheel slipped and the traction bound backed off (wbc.traction)

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def total_faults(self) -> int:
        return self.qp_failed + self.qp_timeout + self.balance_diverged + self.invalid_input


def safe_leg_torque(cfg: WbcConfig, q_leg, qd_leg, q_leg_target, support=None) -> np.ndarray:
    """PD to the leg target with damping (+ optional static support torque), clipped [Nm]."""
    q_leg = np.nan_to_num(np.asarray(q_leg, float), nan=0.0, posinf=0.0, neginf=0.0)
    qd_leg = np.nan_to_num(np.asarray(qd_leg, float), nan=0.0, posinf=0.0, neginf=0.0)
    tau = cfg.safe_leg_kp * (q_leg_target - q_leg) - cfg.safe_leg_kd * qd_leg
    if support is not None and np.all(np.isfinite(support)):
        tau = tau + support
    return np.clip(tau, -cfg.leg_torque_limit, cfg.leg_torque_limit)


def damped_wheel_torque(cfg: WbcConfig, wheel_rate) -> np.ndarray:
    w = np.nan_to_num(np.asarray(wheel_rate, float), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(-cfg.safe_wheel_kd * w, -cfg.wheel_torque_limit, cfg.wheel_torque_limit)


def sanitize_action(action: np.ndarray, torque_limit: np.ndarray, arm_lo: np.ndarray,
                    arm_hi: np.ndarray, arm_default: np.ndarray) -> tuple[np.ndarray, bool]:
    """Replace non-finite entries and clip to limits; returns (action, changed)."""
    a = np.asarray(action, float).copy()
    n_t = len(torque_limit)
    if (np.isfinite(a).all() and (np.abs(a[:n_t]) <= torque_limit).all()
            and (a[n_t:] >= arm_lo).all() and (a[n_t:] <= arm_hi).all()):
        return a, False  # the usual case: nothing to fix
    bad = ~np.isfinite(a)
    a[:n_t][bad[:n_t]] = 0.0
    a[n_t:][bad[n_t:]] = arm_default[bad[n_t:]]
    clipped_t = np.clip(a[:n_t], -torque_limit, torque_limit)
    clipped_a = np.clip(a[n_t:], arm_lo, arm_hi)
    changed = bool(bad.any() or np.any(clipped_t != a[:n_t]) or np.any(clipped_a != a[n_t:]))
    a[:n_t], a[n_t:] = clipped_t, clipped_a
    return a, changed
