"""Reward-aware curriculum for the gripper target (paper: Method, Reward-Aware Curriculum; Exp.).

Reading chosen (docs/design.md notes the paper's two descriptions differ): the gripper target
is placed at an offset from the gripper's reset position, offset ~ N(0, diag(std^2)) per axis
(x, y, z of the arm frame, metres). `std` starts small (`start_std`), so early targets are
reachable almost without moving, and widens by `step` (paper: [0.5, 0.1, 0.1] m) -- clipped at
`max_std` -- every time the mean manipulation reward of an update exceeds `reward_fraction`
(90 %) of its maximum. It never narrows. Which reward is fed in is the env's choice; the natural
one is the per-step gripper-position tracking term, whose maximum is its scale (1.0).

Also here: `LevelCurriculum`, the same rule on a scalar level (the randomisation's), and
`KernelSharpening`, the same rule on the width k of the hand's tracking kernels exp(-k e^2), which
narrow (k grows) as the hand gets precise: a kernel that is 0.94 of its maximum at a 1.7 cm error
asks little of millimetres.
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


# kernels the sharpening curriculum may narrow, with the RewardConfig field of their start width
SHARPENABLE_TERMS: dict[str, str] = {"gripper_pos_tracking": "gripper_pos_k",
                                     "gripper_rot_tracking": "gripper_rot_k"}


@dataclass(frozen=True)
class KernelSharpeningConfig(FromDict):
    """The hand's tracking kernels exp(-k e^2) narrowed as the policy gets precise: the paper's
    90 % rule applied to the kernel width instead of the target range.

    Each term of SHARPENABLE_TERMS that is active (scale > 0) is handled apart: whenever an
    update's mean of the term (`reward/<term>`) exceeds `reward_fraction` of its maximum (the
    term's scale; exp kernels peak at 1), its k is multiplied by `factor`, clipped at its
    maximum, and the next `cooldown_updates` updates are ignored for that term (the reward
    critic refits to the narrower kernel). k starts at the RewardConfig's width and never falls.
    At width k the kernel is exp(-1) at an error of 1/sqrt(k): exp(-200 e^2) (finetune.yaml)
    is still 0.94 at 1.7 cm; exp(-5000 e^2) is 0.61 at 1 cm and 0.96 at 3 mm.

    enabled: False (default) leaves the kernels at the RewardConfig's widths.
    factor: geometric step (> 1).
    max_gripper_pos_k [1/m^2], max_gripper_rot_k [1/rad^2]: the widths it stops at.
    """

    enabled: bool = False
    factor: float = 1.5
    max_gripper_pos_k: float = 5000.0
    max_gripper_rot_k: float = 500.0
    reward_fraction: float = 0.9
    cooldown_updates: int = 10

    def __post_init__(self) -> None:
        if not self.factor > 1.0:
            raise ValueError(f"KernelSharpeningConfig.factor must be > 1, got {self.factor!r}")
        if not (self.max_gripper_pos_k > 0.0 and self.max_gripper_rot_k > 0.0):
            raise ValueError("KernelSharpeningConfig.max_gripper_pos_k and max_gripper_rot_k "
                             "must be > 0")
        if not 0.0 < self.reward_fraction < 1.0:
            raise ValueError("KernelSharpeningConfig.reward_fraction must be in (0, 1), got "
                             f"{self.reward_fraction!r}")
        if self.cooldown_updates < 0:
            raise ValueError("KernelSharpeningConfig.cooldown_updates must be >= 0")

    def max_k(self, term: str) -> float:
        """The width [1/unit^2] the term stops at."""
        return {"gripper_pos_tracking": self.max_gripper_pos_k,
                "gripper_rot_tracking": self.max_gripper_rot_k}[term]


class KernelSharpening:
    """Per-term kernel widths that grow on success; checkpointable. The caller applies `k` to
    its reward set (learning.rewards.RewardSet.set_kernel_k) after each `update`."""

    def __init__(self, config: KernelSharpeningConfig, start_k: dict[str, float],
                 max_reward: dict[str, float]):
        """start_k: {term: k} the widths it starts from; max_reward: {term: the term's peak
        per-step value (its scale)}; only terms in both and in SHARPENABLE_TERMS with a
        positive peak are sharpened."""
        self.cfg = config
        self.terms = tuple(t for t in SHARPENABLE_TERMS
                           if t in start_k and max_reward.get(t, 0.0) > 0.0)
        self.k = {t: float(start_k[t]) for t in self.terms}
        self.max_reward = {t: float(max_reward[t]) for t in self.terms}
        self.level = {t: 0 for t in self.terms}  # sharpenings so far per term
        self._cooldown = {t: 0 for t in self.terms}

    @classmethod
    def for_rewards(cls, config: KernelSharpeningConfig, rewards) -> KernelSharpening:
        """Starting from a RewardSet's present widths, its scales as the maxima."""
        return cls(config, {t: rewards.kernel_k[t] for t in SHARPENABLE_TERMS},
                   {t: rewards.scales[t] for t in SHARPENABLE_TERMS})

    def update(self, stats: dict[str, float]) -> list[str]:
        """Feed one update's stats (`reward/<term>` means); the terms whose k grew."""
        grown = []
        for t in self.terms:
            if self._cooldown[t] > 0:
                self._cooldown[t] -= 1
                continue
            value = stats.get(f"reward/{t}")
            if value is None or value <= self.cfg.reward_fraction * self.max_reward[t]:
                continue
            new = min(self.k[t] * self.cfg.factor, self.cfg.max_k(t))
            if new <= self.k[t]:
                continue
            self.k[t], self._cooldown[t] = new, self.cfg.cooldown_updates
            self.level[t] += 1
            grown.append(t)
        return grown

    def apply(self, rewards) -> None:
        """Set the present widths on a RewardSet."""
        for t, k in self.k.items():
            rewards.set_kernel_k(t, k)

    def log_dict(self) -> dict[str, float]:
        """{"sharpening/<term>_k": k, "sharpening/<term>_level": sharpenings} for a logger."""
        out = {}
        for t in self.terms:
            out[f"sharpening/{t}_k"] = self.k[t]
            out[f"sharpening/{t}_level"] = float(self.level[t])
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"k": dict(self.k), "level": dict(self.level), "cooldown": dict(self._cooldown)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if set(state["k"]) != set(self.terms):
            raise ValueError(f"sharpening state holds terms {sorted(state['k'])}, this run "
                             f"sharpens {sorted(self.terms)}")
        self.k = {t: float(v) for t, v in state["k"].items()}
        self.level = {t: int(v) for t, v in state["level"].items()}
        self._cooldown = {t: int(state.get("cooldown", {}).get(t, 0)) for t in self.terms}
