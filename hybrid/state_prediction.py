"""The robot's state predicted forward over a measured sensing delay.

Under a sensing delay of d control steps everything a controller reads is d steps old. The WBC's
arm IK places the hand in the yaw frame from the base's measured roll and pitch; while the policy
balances (and sways) under such a delay, the IK corrects for where the base was, and a hand that
holds a knob drifts off it (docs/hybrid.md). The predictor moves the configuration forward over
the delay at the measured velocity, on the configuration manifold (Pinocchio's `integrate`: the
base's body-frame twist, the wheels' angles), and holds the velocity: a first-order prediction
that needs no model of the dynamics. Both conventions of the WorldState are refilled from it.

It predicts no balance: the WBC's balance loop falls under a 2-step latency with the prediction
as without it (its LQR would need the commanded torques over the delay, a Smith predictor), so
the hybrid keeps the base with the policy there and hands the WBC a predicted state for its arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wlm.robot_description.loaders import load_mujoco, load_pinocchio
from wlm.robot_description.state_mapping import StateMapping
from wlm.sim.config import CONTROL_DT
from wlm.sim.world import WorldState


@dataclass(frozen=True)
class StatePredictionConfig:
    max_delay_steps: int = 4  # [control steps] a longer measured delay is predicted this far
    control_dt: float = CONTROL_DT  # [s]

    def __post_init__(self):
        if self.max_delay_steps < 0 or not self.control_dt > 0:
            raise ValueError(f"StatePredictionConfig: max_delay_steps must be >= 0 and "
                             f"control_dt > 0, got {self.max_delay_steps} and {self.control_dt}")


class DelayedStatePredictor:
    """`predictor(state, delay_steps)`: the state `delay_steps` [B] control steps ahead of
    `state` (rows with a delay <= 0, an unknown one among them, as they are)."""

    def __init__(self, cfg: StatePredictionConfig = StatePredictionConfig()):
        self.cfg = cfg
        self.model = load_pinocchio()
        self.mapping = StateMapping(load_mujoco(), self.model)

    def __call__(self, state: WorldState, delay_steps: np.ndarray) -> WorldState:
        steps = np.clip(np.asarray(delay_steps, dtype=float), 0, self.cfg.max_delay_steps)
        rows = np.flatnonzero(steps > 0)
        if not len(rows):
            return state
        horizon = steps * self.cfg.control_dt  # [s] per world
        q = np.array(state.q, dtype=float)
        for i in rows:
            if np.isfinite(state.q[i]).all() and np.isfinite(state.v[i]).all():
                q[i] = pin.integrate(self.model, state.q[i], state.v[i] * horizon[i])
        qpos = np.array(state.qpos, dtype=float)
        qvel = np.array(state.qvel, dtype=float)
        qpos[rows] = self.mapping.q_pin_to_mj(q[rows], near=state.qpos[rows])
        qvel[rows] = self.mapping.v_pin_to_mj(qpos[rows], state.v[rows])
        return WorldState(np.asarray(state.time, float) + horizon, qpos, qvel, q,
                          np.array(state.v, dtype=float))
