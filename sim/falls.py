"""When a robot counts as fallen: one definition for evaluation, learning and monitoring."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .world import Signals


@dataclass(frozen=True)
class FallCriteria:
    max_tilt: float = 1.0  # [rad] base tilt from upright (about 57 degrees)
    min_base_height: float = 0.12  # [m] base origin above ground (stance: about 0.29 m)
    max_arm_contact_force: float = 50.0  # [N] on any arm link: the arm is on the ground

    def tilt(self, signals: Signals) -> np.ndarray:
        """[B] angle [rad] between the base z axis and the world z axis."""
        return np.arccos(np.clip(signals.base_rot_world[:, 2, 2], -1.0, 1.0))

    def fallen(self, signals: Signals) -> np.ndarray:
        """[B] bool."""
        arm_force = np.linalg.norm(signals.arm_contact_force, axis=-1).max(axis=-1)
        return ((self.tilt(signals) > self.max_tilt)
                | (signals.base_pos_world[:, 2] < self.min_base_height)
                | (arm_force > self.max_arm_contact_force))
