"""Integral action on the hand's error around a learned policy: the target the network is shown
is shifted by the integral of the error it leaves, so a steady offset of its learned arm
kinematics is driven out.

A cloned actor's hand settles beside its target: its learned map from a target to the arm's
joint targets carries a pose-dependent bias (about 1.4 cm median one second after a reach,
against 0.3 cm for the WBC's IK, whose step-to-step jitter the clone matches;
`docs/precision.md`). A bias is what an integrator removes, whatever its cause: the network
is asked for `target + z`, where

    dz/dt = ki * (target - hand)          [position: arm frame; orientation: yaw frame, as a
                                           rotation vector acting on the left of the target]

The network stays stateless and unchanged; this is the command shaping a robot's outer loop
would do, computed from what the policy observes (its own measured hand pose and its command).

Anti-windup, so that the loop only trims a free hand and never fights a reach or a contact:
the integral runs only while the error is below `engage_below_*` (a reach in progress is left
alone) and it holds its value while the fingers are closed below `hold_below_opening` of their
stroke (a hand on a lever or a knob is where the object puts it: integrating there builds force
until the grasp slips; it cost a pushed door 9 of 20 episodes); its size is capped at
`max_offset_*`; a jump of the commanded target (a fresh target: more than `reset_jump_*` in one
step) empties it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.config import CONTROL_DT
from wlm.sim.layout import OBS_SLICES

from .config import require_non_negative, require_positive


@dataclass(frozen=True)
class HandErrorIntegralConfig:
    ki_pos: float = 2.0  # [1/s] integral gain on the position error
    ki_rot: float = 3.0  # [1/s] integral gain on the orientation error
    engage_below_pos: float = 0.04  # [m] integrate only while the position error is below
    engage_below_rot: float = 0.2  # [rad] likewise for the orientation error
    max_offset_pos: float = 0.02  # [m] cap on the position shift's norm
    max_offset_rot: float = 0.08  # [rad] cap on the orientation shift's angle
    reset_jump_pos: float = 0.02  # [m] a target step above this in one control period resets
    reset_jump_rot: float = 0.1  # [rad] likewise for the orientation target
    hold_below_opening: float = 0.5  # [fraction of the finger stroke] hold while closed below
    control_dt: float = CONTROL_DT  # [s]

    def __post_init__(self):
        require_non_negative(self, "ki_pos", "ki_rot", "engage_below_pos", "engage_below_rot",
                             "max_offset_pos", "max_offset_rot", "reset_jump_pos",
                             "reset_jump_rot", "hold_below_opening")
        require_positive(self, "control_dt")


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(norm, 1e-12))


class HandErrorIntegral:
    """Per world, the position [m] and orientation [rad] shifts of the hand target. Call
    `shape(obs, finger_q)` once per control step, before the network sees `obs`: it updates
    the integrals from the observed error and returns a copy of `obs` with the shifted targets."""

    def __init__(self, cfg: HandErrorIntegralConfig = HandErrorIntegralConfig()):
        self.cfg = cfg
        self.offset_pos = np.zeros((0, 3))
        self.offset_rot = np.zeros((0, 3))
        self._last_target_pos: np.ndarray | None = None
        self._last_target_rot: np.ndarray | None = None
        self.engaged_steps = 0
        self.steps = 0

    def _ensure(self, n: int) -> None:
        if len(self.offset_pos) != n:
            self.offset_pos = np.zeros((n, 3))
            self.offset_rot = np.zeros((n, 3))
            self._last_target_pos = None
            self._last_target_rot = None

    def reset(self, env_ids: np.ndarray) -> None:
        if len(self.offset_pos):
            self.offset_pos[env_ids] = 0.0
            self.offset_rot[env_ids] = 0.0
        if self._last_target_pos is not None:
            self._last_target_pos[env_ids] = np.nan  # no jump measured across a reset
            self._last_target_rot[env_ids] = np.nan

    def state_dict(self) -> dict:
        return {"offset_pos": self.offset_pos.copy(), "offset_rot": self.offset_rot.copy(),
                **({} if self._last_target_pos is None else
                   {"last_target_pos": self._last_target_pos.copy(),
                    "last_target_rot": self._last_target_rot.copy()})}

    def load_state_dict(self, state: dict) -> None:
        self.offset_pos = np.array(state["offset_pos"], dtype=float)
        self.offset_rot = np.array(state["offset_rot"], dtype=float)
        last = state.get("last_target_pos")
        self._last_target_pos = None if last is None else np.array(last, dtype=float)
        self._last_target_rot = (None if last is None
                                 else np.array(state["last_target_rot"], dtype=float))

    def shape(self, obs: np.ndarray, finger_q: np.ndarray | None = None) -> np.ndarray:
        """finger_q [B, 2]: the finger joints' positions [m] (`StateIndex.finger_q` of the
        robot's qpos), to hold the integral of a closed hand (None: the fingers are taken as
        open)."""
        cfg, s = self.cfg, OBS_SLICES
        n = len(obs)
        self._ensure(n)
        target_pos = obs[:, s["cmd_gripper_pos_arm"]].astype(float)
        target_rv = obs[:, s["cmd_gripper_rotvec_yaw"]].astype(float)
        hand_pos = obs[:, s["gripper_pos_arm"]].astype(float)
        hand_rv = obs[:, s["gripper_rotvec_yaw"]].astype(float)
        finite = np.isfinite(obs).all(1)
        free = finite.copy()
        if finger_q is not None:
            opening = np.asarray(finger_q, dtype=float).mean(1) / DEFAULT_SPEC.params.finger_stroke
            free &= ~(opening < cfg.hold_below_opening)
        target_rot = Rotation.from_rotvec(np.where(finite[:, None], target_rv, 0.0))
        err_pos = target_pos - hand_pos
        err_rot = (target_rot * Rotation.from_rotvec(np.where(finite[:, None], hand_rv, 0.0)
                                                     ).inv()).as_rotvec()
        if self._last_target_pos is not None:
            jump = (np.linalg.norm(target_pos - self._last_target_pos, axis=1) > cfg.reset_jump_pos)
            jump |= ((target_rot * Rotation.from_rotvec(np.nan_to_num(self._last_target_rot)
                                                        ).inv()).magnitude() > cfg.reset_jump_rot)
            jump &= np.isfinite(self._last_target_pos).all(1)
            self.offset_pos[jump] = 0.0
            self.offset_rot[jump] = 0.0
        self._last_target_pos, self._last_target_rot = target_pos.copy(), target_rv.copy()

        dt = cfg.control_dt
        on_pos = free & (np.linalg.norm(err_pos, axis=1) < cfg.engage_below_pos)
        on_rot = free & (np.linalg.norm(err_rot, axis=1) < cfg.engage_below_rot)
        self.offset_pos[on_pos] = _clip_norm(
            self.offset_pos[on_pos] + dt * cfg.ki_pos * err_pos[on_pos], cfg.max_offset_pos)
        self.offset_rot[on_rot] = _clip_norm(
            self.offset_rot[on_rot] + dt * cfg.ki_rot * err_rot[on_rot], cfg.max_offset_rot)
        self.engaged_steps += int(on_pos.sum())
        self.steps += n

        out = obs.copy()
        out[:, s["cmd_gripper_pos_arm"]] = target_pos + self.offset_pos
        shifted = (Rotation.from_rotvec(self.offset_rot) * target_rot).as_rotvec()
        out[:, s["cmd_gripper_rotvec_yaw"]] = np.where(finite[:, None], shifted, target_rv)
        return out
