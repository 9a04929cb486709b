"""`TractionLimit`: the per-wheel torque bound, backed off while a wheel slips.

The wheel torque budget in `WbcConfig.wheel_torque_limit` is the traction on ground of friction
~1. On slipperier ground a wheel driven harder than friction allows spins up, the rim runs ahead
of the hub, and the pendulum loses the ground force it was counting on. Like a car's traction
control, the bound drops to a fraction of the torque that slipped as soon as the rim and hub
speeds part, and regrows once they agree again. (The sim sets the robot down at rest with a wheel
a few mm up, so the landing itself reads as slip for two control steps; the bound regrows from
that within a second.)
"""

from __future__ import annotations

import numpy as np

from .config import WbcConfig


class TractionLimit:
    """Per-wheel torque bound [Nm] from wheel slip (rim speed - hub speed [m/s])."""

    def __init__(self, cfg: WbcConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.limit = self.cfg.wheel_torque_limit
        self.slipping = False

    def update(self, slip: np.ndarray, last_torque: np.ndarray) -> float:
        """slip [2] [m/s] per wheel, last_torque [2] [Nm] the torques that produced it."""
        cfg = self.cfg
        slip = np.abs(np.asarray(slip, float))
        slipping = bool(np.max(slip) > cfg.slip_threshold)
        if slipping:
            worst = float(np.abs(np.asarray(last_torque, float))[np.argmax(slip)])
            self.limit = cfg.traction_backoff * min(self.limit, worst)
        else:
            self.limit += cfg.traction_recovery * cfg.control_dt
        self.limit = float(np.clip(self.limit, cfg.traction_torque_min, cfg.wheel_torque_limit))
        self.slipping = slipping
        return self.limit
