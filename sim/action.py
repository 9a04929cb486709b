"""Turning a 12-d action (sim.layout) into actuator controls, with input checks."""

from __future__ import annotations

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec

from .layout import ACTION_DIM, ACTION_NAMES, ARM_SLICE, ARM_TARGET_JOINTS, TORQUE_JOINTS, TORQUE_SLICE


class ActionError(ValueError):
    """An action of the wrong shape or type, or with non-finite entries."""


def check_action(action, n_envs: int) -> np.ndarray:
    """The action as a float64 [n_envs, 12] array, or an ActionError that says what is wrong."""
    arr = np.asarray(action)
    if arr.dtype.kind != "f":
        raise ActionError(f"action must be a floating-point array, got dtype {arr.dtype}")
    if arr.shape != (n_envs, ACTION_DIM):
        raise ActionError(f"action must have shape ({n_envs}, {ACTION_DIM}) = (n_envs, "
                          f"len(ACTION_NAMES)), got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        envs, cols = np.nonzero(bad)
        names = sorted({ACTION_NAMES[c] for c in cols})
        raise ActionError(f"action has {bad.sum()} non-finite entries (NaN/inf) in env(s) "
                          f"{sorted(set(envs.tolist()))[:8]} at {names}; nothing was applied")
    return arr.astype(np.float64, copy=False)


class ActionMapper:
    """Clips torques to the motor envelope and arm targets to the joint ranges."""

    def __init__(self, spec: RobotSpec = DEFAULT_SPEC, enforce_speed_limit: bool = True):
        self.torque_limit = np.array(spec.efforts(TORQUE_JOINTS))  # [Nm]
        self.speed_limit = np.array([spec.joint(n).velocity for n in TORQUE_JOINTS])  # [rad/s]
        lo, hi = spec.limits(ARM_TARGET_JOINTS)
        self.arm_lower, self.arm_upper = np.array(lo), np.array(hi)
        self.enforce_speed_limit = enforce_speed_limit

    def torques(self, action: np.ndarray, joint_vel: np.ndarray) -> np.ndarray:
        """[B, 6] torques [Nm] within limits; joint_vel [B, 6] of the same joints [rad/s]."""
        tau = np.clip(action[:, TORQUE_SLICE], -self.torque_limit, self.torque_limit)
        if self.enforce_speed_limit:
            # a motor at its no-load speed gives no more torque in the direction of motion
            over = (np.abs(joint_vel) >= self.speed_limit) & (tau * joint_vel > 0)
            tau = np.where(over, 0.0, tau)
        return tau

    def arm_targets(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action[:, ARM_SLICE], self.arm_lower, self.arm_upper)
