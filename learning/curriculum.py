"""Reward-aware curriculum for the gripper target (paper: Method, Reward-Aware Curriculum; Exp.).

Reading chosen (docs/design.md notes the paper's two descriptions differ): the gripper target
is placed at an offset from the gripper's reset position, offset ~ N(0, diag(std^2)) per axis
(x, y, z of the arm frame, metres). `std` starts small (`start_std`), so early targets are
reachable almost without moving, and widens by `step` (paper: [0.5, 0.1, 0.1] m) -- clipped at
`max_std` -- every time the mean manipulation reward of an update exceeds `reward_fraction`
(90 %) of its maximum. It never narrows. Which reward is fed in is the env's choice; the natural
one is the per-step gripper-position tracking term, whose maximum is its scale (1.0).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .config import FromDict

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class CurriculumConfig(FromDict):
    """Per-axis std settings [m] (x, y, z) and the widening rule.

    cooldown_updates: after a widening, this many `update` calls are ignored (the reward of the
        rollout right after a widening still mostly reflects the old range).
    clip_sigmas: sampled offsets are clipped to +-clip_sigmas * std per axis (None: no clip).
    """

    start_std: tuple[float, float, float] = (0.05, 0.05, 0.05)
    step: tuple[float, float, float] = (0.5, 0.1, 0.1)
    max_std: tuple[float, float, float] = (0.25, 0.2, 0.35)
    reward_fraction: float = 0.9
    max_reward: float = 1.0
    cooldown_updates: int = 0
    clip_sigmas: float | None = 2.0

    def __post_init__(self) -> None:
        for name in ("start_std", "step", "max_std"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"CurriculumConfig.{name} needs 3 entries (x, y, z)")
        if any(s < 0 for s in self.step) or any(a > b for a, b in zip(self.start_std,
                                                                          self.max_std)):
            raise ValueError("need step >= 0 and start_std <= max_std per axis")


class RewardCurriculum:
    """Target-offset std that widens on success; checkpointable."""

    def __init__(self, config: CurriculumConfig | None = None):
        self.cfg = config or CurriculumConfig()
        self._std = np.asarray(self.cfg.start_std, dtype=np.float64)
        self.level = 0  # number of widenings so far
        self._cooldown = 0

    @property
    def std(self) -> np.ndarray:
        """Current per-axis std (3,) [m] (a copy)."""
        return self._std.copy()

    @property
    def threshold(self) -> float:
        return self.cfg.reward_fraction * self.cfg.max_reward

    def update(self, mean_reward: float) -> bool:
        """Feed one update's mean manipulation reward; widen when above threshold. True if widened."""
        if self._cooldown > 0:
            self._cooldown -= 1
            return False
        if mean_reward <= self.threshold:
            return False
        new = np.minimum(self._std + np.asarray(self.cfg.step), np.asarray(self.cfg.max_std))
        new = np.maximum(new, self._std)  # never narrows, even if max_std was lowered
        if np.array_equal(new, self._std):
            return False
        self._std = new
        self.level += 1
        self._cooldown = self.cfg.cooldown_updates
        return True

    def sample(self, rng: np.random.Generator | torch.Generator, n: int
               ) -> np.ndarray | torch.Tensor:
        """n target offsets (n, 3) [m]: numpy array for a numpy Generator, tensor for a torch one
        (on the generator's device)."""
        torch = sys.modules.get("torch")  # only a torch caller can pass a torch.Generator
        if torch is not None and isinstance(rng, torch.Generator):
            std = torch.as_tensor(self._std, dtype=torch.float32, device=rng.device)
            out = torch.randn(n, 3, generator=rng, device=rng.device) * std
            if self.cfg.clip_sigmas is not None:
                lim = self.cfg.clip_sigmas * std
                out = torch.maximum(torch.minimum(out, lim), -lim)
            return out
        out = rng.standard_normal((n, 3)) * self._std
        if self.cfg.clip_sigmas is not None:
            lim = self.cfg.clip_sigmas * self._std
            out = np.clip(out, -lim, lim)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"std": self._std.tolist(), "level": self.level, "cooldown": self._cooldown}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._std = np.asarray(state["std"], dtype=np.float64)
        self.level = int(state["level"])
        self._cooldown = int(state.get("cooldown", 0))


@dataclass(frozen=True)
class LevelCurriculumConfig(FromDict):
    """A scalar difficulty level in [0, 1] (e.g. the domain-randomisation level, sim.randomization)
    that rises by `step` whenever the logged `signal` of an update exceeds `reward_fraction` of
    `max_reward` (the paper's 90 % rule, applied to the disturbance level). `enabled` False keeps
    the level where the randomisation config starts it."""

    enabled: bool = False
    start: float = 0.25
    step: float = 0.25
    signal: str = "reward/lin_vel_tracking"
    max_reward: float = 1.0
    reward_fraction: float = 0.9
    cooldown_updates: int = 5

    def __post_init__(self) -> None:
        if not (0.0 <= self.start <= 1.0 and self.step >= 0.0):
            raise ValueError("LevelCurriculumConfig needs start in [0, 1] and step >= 0")


class LevelCurriculum:
    """The level of a `LevelCurriculumConfig`; never falls; checkpointable."""

    def __init__(self, config: LevelCurriculumConfig | None = None):
        self.cfg = config or LevelCurriculumConfig()
        self.level = float(self.cfg.start)
        self._cooldown = 0

    def update(self, stats: dict[str, float]) -> bool:
        """Feed one update's stats; True if the level rose."""
        if self._cooldown > 0:
            self._cooldown -= 1
            return False
        value = stats.get(self.cfg.signal)
        if value is None or value <= self.cfg.reward_fraction * self.cfg.max_reward:
            return False
        new = min(1.0, self.level + self.cfg.step)
        if new <= self.level:
            return False
        self.level, self._cooldown = new, self.cfg.cooldown_updates
        return True

    def state_dict(self) -> dict[str, Any]:
        return {"level": self.level, "cooldown": self._cooldown}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.level, self._cooldown = float(state["level"]), int(state.get("cooldown", 0))
