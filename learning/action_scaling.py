"""The policy's normalised action <-> the 12-d physical action (sim.layout).

physical = offset + scale * normalised, per entry: six wheel-leg torques [Nm] at
`torque_scale` Nm per unit around zero, six arm joint position targets [rad] at `arm_scale` rad per
unit around a reference:

- `arm_reference = "measured"` (default): the arm angles the policy observes (`obs[arm_q]`), so
  the arm output is a joint-space step from where the arm is. The policy then closes a feedback
  loop on the gripper error (a steady offset in its output is corrected on the next step), where
  absolute targets have to reproduce the inverse kinematics of the whole workspace from the
  command alone. Measured here with the WBC's wheel-leg torques and a cloned arm (same data, same
  network): steady gripper error 0.67 cm relative vs 1.59 cm absolute.
- `arm_reference = "ready"`: the ready pose of the robot spec (files written before the option
  have no `arm_reference` and mean this; `from_saved` reads them so).

Deployed policies (TorchScript/ONNX) output normalised actions; their metadata carries this
mapping as `action_offset`, `action_scale` and `action_offset_obs_index` (the observation entry
added to each action entry, -1 for none).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import ACTION_DIM, ARM_SLICE, OBS_SLICES, TORQUE_JOINTS, TORQUE_SLICE

from .config import from_dict

ARM_REFERENCES = ("measured", "ready")


@dataclass(frozen=True)
class ActionScaling:
    """physical = offset + scale * normalised, per action entry (sim.layout order)."""

    torque_scale: float = 10.0  # [Nm] per unit
    arm_scale: float = 1.0  # [rad] per unit, around `arm_reference`
    arm_reference: str = "measured"

    def __post_init__(self) -> None:
        if self.arm_reference not in ARM_REFERENCES:
            raise ValueError(f"ActionScaling.arm_reference must be one of {ARM_REFERENCES}, got "
                             f"{self.arm_reference!r}")
        if self.torque_scale == 0 or self.arm_scale == 0:
            raise ValueError("ActionScaling scales must be non-zero")

    @classmethod
    def from_saved(cls, data: dict[str, Any] | None) -> ActionScaling:
        """From a checkpoint's or export's dict; one without `arm_reference` predates the
        option and meant the ready pose."""
        data = dict(data or {})
        data.setdefault("arm_reference", "ready")
        return from_dict(cls, data)

    @property
    def relative(self) -> bool:
        return self.arm_reference == "measured"

    def offset(self, obs: np.ndarray | None = None) -> np.ndarray:
        """[12] (ready reference) or [B, 12] with the arm angles of `obs` [B, OBS_DIM] (measured)."""
        off = np.zeros(ACTION_DIM)
        if not self.relative:
            off[ARM_SLICE] = [DEFAULT_SPEC.nominal[n] for n in DEFAULT_SPEC.arm_joints]
            return off
        if obs is None:
            raise ValueError("the arm targets of this scaling are relative to the measured arm "
                             "angles: pass the observation the policy acted on")
        obs = np.asarray(obs, dtype=np.float64)
        out = np.zeros(obs.shape[:-1] + (ACTION_DIM,))
        out[..., ARM_SLICE] = obs[..., OBS_SLICES["arm_q"]]
        return out

    def scale(self) -> np.ndarray:
        sc = np.empty(ACTION_DIM)
        sc[TORQUE_SLICE], sc[ARM_SLICE] = self.torque_scale, self.arm_scale
        return sc

    def offset_obs_index(self) -> list[int]:
        """Per action entry, the observation entry added to it (-1: none)."""
        idx = [-1] * ACTION_DIM
        if self.relative:
            arm_q = OBS_SLICES["arm_q"]
            for k, j in enumerate(range(ARM_SLICE.start, ARM_SLICE.stop)):
                idx[j] = arm_q.start + k
        return idx

    def to_physical(self, normalised: np.ndarray, obs: np.ndarray | None = None) -> np.ndarray:
        return self.offset(obs) + self.scale() * normalised

    def to_normalised(self, physical: np.ndarray, obs: np.ndarray | None = None) -> np.ndarray:
        return (physical - self.offset(obs)) / self.scale()

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) normalised actions that can still have an effect: torques up to the motor
        limits [Nm], arm targets over the joint ranges [rad] (relative: any step from one end of
        a range to the other). Beyond them the physical action is clipped (torques by the env,
        arm targets by MuJoCo's control range)."""
        effort = np.array(DEFAULT_SPEC.efforts(TORQUE_JOINTS))
        arm_lo, arm_hi = (np.array(x) for x in DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints))
        lo, hi = np.empty(ACTION_DIM), np.empty(ACTION_DIM)
        lo[TORQUE_SLICE], hi[TORQUE_SLICE] = -effort, effort
        if self.relative:
            lo[ARM_SLICE], hi[ARM_SLICE] = arm_lo - arm_hi, arm_hi - arm_lo
        else:
            ready = self.offset()[ARM_SLICE]
            lo[ARM_SLICE], hi[ARM_SLICE] = arm_lo - ready, arm_hi - ready
        lo, hi = lo / self.scale(), hi / self.scale()
        return np.minimum(lo, hi), np.maximum(lo, hi)  # a negative scale swaps them
