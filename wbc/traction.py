"""`TractionLimit`: the per-wheel torque bound, backed off while a wheel slips.

The wheel torque budget in `WbcConfig.wheel_torque_limit` is the traction on ground of friction
~1. On slipperier ground a wheel driven harder than friction allows spins up, the rim runs ahead
of the hub, and the pendulum loses the ground force it was counting on. Like a car's traction
control, the bound drops to a fraction of the torque that slipped as soon as the rim and hub
speeds part, and regrows once they agree again. (The sim sets the robot down at rest with a wheel
a few mm up, so the landing itself reads as slip for two control steps; at 20 Nm/s the bound
regrows from its 1 Nm floor in 0.2 s.)
"""

from __future__ import annotations

import numpy as np

from .config import WbcConfig


class TractionLimit:
    """Torque bound [Nm] of each wheel (left, right) from its slip (rim - hub speed [m/s]).

    Each wheel has its own bound: after a sideways push one wheel may lift and spin freely while
    the other still carries the robot, and that one must keep its full torque.
    """

    def __init__(self, cfg: WbcConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.limit = np.full(2, self.cfg.wheel_torque_limit)
        self.slipping = np.zeros(2, dtype=bool)

    def update(self, slip: np.ndarray, last_torque: np.ndarray) -> np.ndarray:
        """slip [2] [m/s] per wheel, last_torque [2] [Nm] the torques that produced it;
        returns the bounds [2] [Nm] for this step."""
        cfg = self.cfg
        limits, slipping = [], []
        for s, tau, limit in zip(np.asarray(slip, float).tolist(),
                                 np.asarray(last_torque, float).tolist(), self.limit.tolist()):
            # only slip the torque drives counts: a wheel spun ahead of the ground or braked
            # behind it; a push that drags the wheels along is no sign of too much torque
            slips = s * tau > 0 and abs(s) > cfg.slip_threshold
            new = (cfg.traction_backoff * min(limit, abs(tau)) if slips
                   else limit + cfg.traction_recovery * cfg.control_dt)
            limits.append(min(max(new, cfg.traction_torque_min), cfg.wheel_torque_limit))
            slipping.append(slips)
        self.slipping = np.array(slipping)
        self.limit = np.array(limits)
        return self.limit.copy()
