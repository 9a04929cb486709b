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
        return TractionLimit.update_batch([self], np.asarray(slip, float)[None],
                                          np.asarray(last_torque, float)[None])[0]

    @staticmethod
    def update_batch(limits: list["TractionLimit"], slip: np.ndarray,
                     last_torque: np.ndarray) -> np.ndarray:
        """`update` of a batch of worlds: slip and last_torque [B, 2]; returns [B, 2]."""
        cfg = limits[0].cfg
        limit = np.array([lim.limit for lim in limits])
        # only slip the torque drives counts: a wheel spun ahead of the ground or braked behind
        # it; a push that drags the wheels along is no sign of too much torque
        slipping = (slip * last_torque > 0) & (np.abs(slip) > cfg.slip_threshold)
        backed_off = cfg.traction_backoff * np.minimum(limit, np.abs(last_torque))
        regrown = limit + cfg.traction_recovery * cfg.control_dt
        new = np.minimum(np.maximum(np.where(slipping, backed_off, regrown),
                                    cfg.traction_torque_min), cfg.wheel_torque_limit)
        for i, lim in enumerate(limits):
            lim.limit, lim.slipping = new[i], slipping[i]
        return new.copy()
