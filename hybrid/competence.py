"""Which controller each layer of the action should come from, chosen by measured competence.

The two controllers are good at different things (measured, docs/hybrid.md):
- the WBC's arm IK puts the hand within 0.6 cm of its target (the policy 1.7 cm) and grasps a
  door lever, a knob or a baton in every seeded episode; its balance LQR tracks speed to
  0.037 m/s (the policy 0.060);
- the policy, trained under randomised latency, balances with its sensing two control steps
  (40 ms) late, where the WBC's balance loop falls in every episode.

So the arbiter gives the WBC both layers by default and hands the policy the base layer (wheel
and leg torques) once a measured actuation delay (`hybrid.actuation_delay`) reaches
`policy_base_delay` control steps; the arm stays with the WBC's IK, which tracks the hand in
the arm's own frame and keeps grasping under that delay. While the delay is still unknown (the
first ~0.15 s after a reset, or a robot that excites too little to tell), the base goes to
`unknown_base`, and to the WBC once `unknown_timeout` passes without a reading. Hysteresis: a
delay must be read `confirm_steps` steps in a row to hand the base to the policy, and stay below
the threshold `return_time` seconds before the WBC balances again.

Where the policy balances on a measured delay, the WBC (then driving the arm alone) acts on the
state predicted over that delay (`hybrid.state_prediction`): its IK places the hand from where
the base is, not from where it was.

The safety monitors of `hybrid.monitors` act on top of this: a tripped monitor still hands its
layer (or the whole action) to the WBC (`hybrid.supervisor`), except the base where the policy
balances on a measured delay (`base_delay_over_monitors`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wlm.sim.layout import ACTION_DIM, ARM_SLICE, TORQUE_SLICE

from .actuation_delay import ActuationDelayEstimator, DelayEstimatorConfig
from .state_prediction import StatePredictionConfig

LAYERS = ("base", "arm")
POLICY, WBC = "policy", "wbc"


@dataclass(frozen=True)
class CompetenceConfig:
    delay: DelayEstimatorConfig = field(default_factory=DelayEstimatorConfig)
    # [control steps] measured delay from which the policy balances (with one step of delay
    # both balance nominally, but the WBC fell in a third of the suite's combined episodes, a
    # 1-step latency among them, the policy in 8 %)
    policy_base_delay: int = 1
    confirm_steps: int = 3  # consecutive readings at or above it before the policy takes the base
    return_time: float = 1.0  # [s] readings below it this long before the WBC balances again
    unknown_base: str = POLICY  # who balances while the delay is unknown
    # [s] after this long without a reading the WBC balances (None: never); a robot that
    # excites too little to tell stands still, where the policy's slow sway moved the hand the
    # WBC's IK was placing on a knob
    unknown_timeout: float | None = 1.0
    arm: str = WBC  # who drives the arm targets: "wbc" (its IK), or "policy"
    # a monitor's trip does not hand the base to the WBC where the policy balances on a measured
    # delay: the WBC's balance is the one known to fail there
    base_delay_over_monitors: bool = True
    # where the policy balances on a measured delay, the WBC's arm acts on the state predicted
    # over it (hybrid.state_prediction; None: on the late readings as they are)
    predict_fallback_state: StatePredictionConfig | None = field(
        default_factory=StatePredictionConfig)

    def __post_init__(self):
        if self.policy_base_delay < 0 or self.confirm_steps < 1:
            raise ValueError("policy_base_delay must be >= 0 and confirm_steps >= 1")
        if self.unknown_timeout is not None and not (self.unknown_timeout >= 0
                                                     and np.isfinite(self.unknown_timeout)):
            raise ValueError(f"unknown_timeout must be None or a finite number >= 0 s, got "
                             f"{self.unknown_timeout}")
        if not (self.return_time >= 0 and np.isfinite(self.return_time)):
            raise ValueError(f"return_time must be a finite number >= 0 s, got {self.return_time}")
        for name in ("unknown_base", "arm"):
            if getattr(self, name) not in (POLICY, WBC):
                raise ValueError(f"{name} must be {POLICY!r} or {WBC!r}, not {getattr(self, name)!r}")


class CompetenceArbiter:
    """Per world and layer, whether the WBC (the supervisor's fallback) should act.

    `update(obs, sent_action)` after each control step; `wbc_columns()` [B, ACTION_DIM] bool
    where the WBC's action should go out; `policy_base` [B] bool; `delay` [B] the estimate."""

    def __init__(self, n_envs: int, cfg: CompetenceConfig = CompetenceConfig()):
        self.cfg = cfg
        self.estimator = ActuationDelayEstimator(n_envs, cfg.delay)
        self.return_steps = int(np.ceil(cfg.return_time / cfg.delay.control_dt - 1e-9))
        self.timeout_steps = (None if cfg.unknown_timeout is None else
                              int(np.ceil(cfg.unknown_timeout / cfg.delay.control_dt - 1e-9)))
        self._undecided_steps = np.zeros(n_envs, dtype=int)
        self.policy_base = np.full(n_envs, cfg.unknown_base == POLICY)
        self.decided = np.zeros(n_envs, bool)  # the base has been placed since the reset
        self._above = np.zeros(n_envs, dtype=int)  # consecutive readings >= the threshold
        self._below = np.zeros(n_envs, dtype=int)  # consecutive readings under it
        self.switches = 0
        # placements of the base with the policy on a measured delay (also where it stayed there
        # from the reset, the delay still unknown)
        self.delay_placements = 0

    @property
    def n_envs(self) -> int:
        return len(self.policy_base)

    @property
    def delay(self) -> np.ndarray:
        return self.estimator.delay

    def reset(self, env_ids: np.ndarray) -> None:
        ids = np.asarray(env_ids, dtype=int)
        self.estimator.reset(ids)
        self.policy_base[ids] = self.cfg.unknown_base == POLICY
        self.decided[ids] = False
        self._above[ids] = 0
        self._below[ids] = 0
        self._undecided_steps[ids] = 0

    def update(self, obs: np.ndarray, sent_action: np.ndarray) -> np.ndarray:
        """Feed one step; returns the worlds [ids] whose base changed hands."""
        d = self.estimator.update(obs, sent_action)
        read = d >= 0
        high = read & (d >= self.cfg.policy_base_delay)
        low = read & ~high
        self._above = np.where(high, self._above + 1, 0)
        self._below = np.where(low, self._below + 1, 0)
        before = self.policy_base.copy()
        to_policy = self._above >= self.cfg.confirm_steps
        # the first placement after a reset needs only the confirmation; later returns the hold
        hold = np.where(self.decided, max(1, self.return_steps), self.cfg.confirm_steps)
        to_wbc = self._below >= hold
        self.policy_base = np.where(to_policy, True, np.where(to_wbc, False, self.policy_base))
        self.delay_placements += int((to_policy & (~before | ~self.decided)).sum())
        self.decided |= to_policy | to_wbc
        if self.timeout_steps is not None:
            self._undecided_steps = np.where(self.decided, 0, self._undecided_steps + 1)
            stale = ~self.decided & (self._undecided_steps >= self.timeout_steps)
            self.policy_base &= ~stale
        changed = np.flatnonzero(before != self.policy_base)
        self.switches += len(changed)
        return changed

    def delay_base(self) -> np.ndarray:
        """[B] bool: the policy balances because a delay was measured (not merely unknown)."""
        return self.policy_base & self.decided

    def wbc_columns(self) -> np.ndarray:
        """[B, ACTION_DIM] bool: the action entries the WBC should supply."""
        cols = np.zeros((self.n_envs, ACTION_DIM), bool)
        cols[:, TORQUE_SLICE] = ~self.policy_base[:, None]
        cols[:, ARM_SLICE] = self.cfg.arm == WBC
        return cols
