"""Domain randomisation: per-episode draws of the world's physics and of what the controller sees.

Each world draws, at its reset, a ground friction, a payload at the grasp point, a base-mass
scale, a motor strength per wheel-leg joint, a sensor-noise level and a latency, and it is
pushed at random times within the episode. Every draw is uniform in its range and comes from the
randomiser's own seeded generator, so a run is reproducible from its seed. The physics goes
through the `BatchedWorld` interface; pushes and perception use the same code as the named
robustness cases (`sim.disturbances.push_base`, `sim.perception`), so a trained-on draw and an
evaluated case mean the same thing.

Level. `level` in [0, 1] scales every range towards its nominal value (friction 1, no payload,
scale 1, no push, no noise, no latency): at level l a range (lo, hi) becomes
(nom + l (lo - nom), nom + l (hi - nom)). Level 1 is the configured range; a curriculum raises
the level as the policy copes (learning.curriculum.LevelCurriculum).

Presets (`RANDOMIZATION_PRESETS`): `none` changes nothing (the env is exactly the nominal one and
no random number is drawn); `robust` spans the disturbances this robot meets (ranges chosen to
stay physical for the 13.7 kg robot, see docs/randomization.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .disturbances import push_base
from .layout import TORQUE_JOINTS
from .perception import LatencyBuffer, delayed, noisy_view
from .world import BatchedWorld, WorldState

Range = tuple[float, float]

#: the value of each ranged field that means "not randomised"
NOMINAL_VALUES: dict[str, float] = {
    "friction": 1.0, "payload_kg": 0.0, "mass_scale": 1.0, "motor_strength": 1.0,
    "push_impulse_Ns": 0.0, "velocity_noise": 0.0, "joint_noise": 0.0, "latency_steps": 0.0,
}


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges (lo, hi) of the per-episode draws at level 1.

    friction: wheel-ground sliding friction. payload_kg: point mass at the grasp point [kg],
    that no controller is told about. mass_scale: scale of the base body's mass and inertia.
    motor_strength: scale of the delivered wheel-leg torque, drawn per joint. push_impulse_Ns:
    magnitude of a horizontal push [N s] in a random direction; pushes come at exponentially
    distributed intervals of mean `push_interval_s` [s] (0: no pushes). velocity_noise [m/s,
    rad/s] and joint_noise [rad]: std of the sensor noise of the episode (sim.perception).
    latency_steps: whole control steps between measuring and acting. nominal_fraction: share of
    episodes that draw nothing (the nominal world), so that precision on nominal ground is not
    traded for robustness. level: the starting level.
    """

    friction: Range = (1.0, 1.0)
    payload_kg: Range = (0.0, 0.0)
    mass_scale: Range = (1.0, 1.0)
    motor_strength: Range = (1.0, 1.0)
    push_impulse_Ns: Range = (0.0, 0.0)
    push_interval_s: float = 0.0
    velocity_noise: Range = (0.0, 0.0)
    joint_noise: Range = (0.0, 0.0)
    latency_steps: tuple[int, int] = (0, 0)
    nominal_fraction: float = 0.0
    level: float = 1.0

    def __post_init__(self) -> None:
        for name in NOMINAL_VALUES:
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
                raise ValueError(f"randomization.{name} must be a finite range (lo <= hi), "
                                 f"got {(lo, hi)}")
        positive = ("friction", "mass_scale")
        if any(getattr(self, n)[0] <= 0 for n in positive):
            raise ValueError(f"randomization ranges of {positive} must stay > 0")
        if any(getattr(self, n)[0] < 0 for n in NOMINAL_VALUES if n not in positive):
            raise ValueError("randomization payload, strength, push, noise and latency must be >= 0")
        if self.push_interval_s < 0:
            raise ValueError("randomization.push_interval_s must be >= 0 (0: no pushes)")
        if not 0.0 <= self.nominal_fraction <= 1.0:
            raise ValueError("randomization.nominal_fraction must lie in [0, 1]")
        if not 0.0 <= self.level <= 1.0:
            raise ValueError(f"randomization.level must lie in [0, 1], got {self.level}")

    @classmethod
    def preset(cls, name: str) -> RandomizationConfig:
        try:
            return RANDOMIZATION_PRESETS[name]
        except KeyError:
            raise ValueError(f"unknown randomization preset {name!r}; known: "
                             f"{', '.join(RANDOMIZATION_PRESETS)}") from None

    @property
    def enabled(self) -> bool:
        """False when every range is its nominal value (the world is never touched)."""
        return any(tuple(getattr(self, n)) != (v, v) for n, v in NOMINAL_VALUES.items())

    @property
    def pushes(self) -> bool:
        return self.push_interval_s > 0 and self.push_impulse_Ns[1] > 0

    def range_at(self, name: str, level: float) -> Range:
        """The range of field `name` at curriculum level `level`."""
        nom = NOMINAL_VALUES[name]
        lo, hi = getattr(self, name)
        return nom + level * (lo - nom), nom + level * (hi - nom)


RANDOMIZATION_PRESETS: dict[str, RandomizationConfig] = {
    "none": RandomizationConfig(),
    "robust": RandomizationConfig(
        friction=(0.3, 1.2), payload_kg=(0.0, 1.5), mass_scale=(0.9, 1.1),
        motor_strength=(0.85, 1.1), push_impulse_Ns=(0.0, 15.0), push_interval_s=4.0,
        velocity_noise=(0.0, 0.05), joint_noise=(0.0, 0.005), latency_steps=(0, 2)),
}


@dataclass
class EpisodeDraws:
    """What each world drew for its current episode, [B] (motor strength [B, 6])."""

    friction: np.ndarray
    payload_kg: np.ndarray
    mass_scale: np.ndarray
    motor_strength: np.ndarray
    velocity_noise: np.ndarray
    joint_noise: np.ndarray
    latency_steps: np.ndarray

    @classmethod
    def nominal(cls, n: int) -> EpisodeDraws:
        return cls(friction=np.ones(n), payload_kg=np.zeros(n), mass_scale=np.ones(n),
                   motor_strength=np.ones((n, len(TORQUE_JOINTS))), velocity_noise=np.zeros(n),
                   joint_noise=np.zeros(n), latency_steps=np.zeros(n, dtype=int))


class DomainRandomizer:
    """Draws, applies and perceives the randomisation of a batch of worlds.

    Call `reset(ids)` right after `world.reset(ids)`, `before_step(episode_step)` before each
    `world.step` (pushes), and `perceive(obs, state)` on what the world reports (noise, latency).
    """

    def __init__(self, world: BatchedWorld, config: RandomizationConfig,
                 rng: np.random.Generator):
        self.world, self.cfg, self.rng = world, config, rng
        self.level = float(config.level)
        n = world.n_envs
        self.draws = EpisodeDraws.nominal(n)
        self._next_push = np.full(n, np.inf)  # episode step of each world's next push
        self._latency = LatencyBuffer(n, config.latency_steps[1])
        self.pushes_applied = 0

    @property
    def enabled(self) -> bool:
        return self.cfg.enabled

    def _uniform(self, name: str, shape) -> np.ndarray:
        lo, hi = self.cfg.range_at(name, self.level)
        return self.rng.uniform(lo, hi, shape)

    def reset(self, env_ids: np.ndarray) -> None:
        """Fresh draws for the given worlds, applied to their physics."""
        ids = np.asarray(env_ids, int)
        if not self.enabled or not len(ids):
            return
        n, d, w = len(ids), self.draws, self.world
        calm = (self.rng.random(n) < self.cfg.nominal_fraction if self.cfg.nominal_fraction > 0
                else np.zeros(n, dtype=bool))  # worlds that stay nominal this episode
        # drawn in this order (the seeded runs depend on it)
        for name in ("friction", "payload_kg", "mass_scale", "motor_strength", "velocity_noise",
                     "joint_noise"):
            shape = (n, len(TORQUE_JOINTS)) if name == "motor_strength" else n
            draw = self._uniform(name, shape)
            mask = calm[:, None] if draw.ndim == 2 else calm
            getattr(d, name)[ids] = np.where(mask, NOMINAL_VALUES[name], draw)
        lo, hi = self.cfg.range_at("latency_steps", self.level)
        d.latency_steps[ids] = np.where(calm, 0, self.rng.integers(round(lo), round(hi) + 1, n))
        w.set_friction(d.friction[ids], ids)
        w.set_payload(d.payload_kg[ids], ids)
        w.set_mass_scale(d.mass_scale[ids], ids)
        w.set_motor_strength(d.motor_strength[ids], ids)
        self._latency.set_delay(d.latency_steps[ids], ids)
        self._latency.reset(ids)
        gap = self._push_gap(n) if self.cfg.pushes else np.full(n, np.inf)
        self._next_push[ids] = np.where(calm, np.inf, gap)

    def _push_gap(self, n: int) -> np.ndarray:
        """Control steps to the next push (at least one)."""
        mean_steps = self.cfg.push_interval_s / self.world.control_dt
        return 1.0 + self.rng.exponential(mean_steps, n)

    def before_step(self, episode_step: np.ndarray) -> None:
        """Pushes on the worlds whose next push is due at this episode step."""
        if not self.enabled or not self.cfg.pushes:
            return
        due = np.flatnonzero(episode_step >= self._next_push)
        if not due.size:
            return
        impulse = self._uniform("push_impulse_Ns", due.size)
        angle = self.rng.uniform(-np.pi, np.pi, due.size)
        push_base(self.world, impulse, angle, due, self.draws.payload_kg[due])
        self._next_push[due] = episode_step[due] + self._push_gap(due.size)
        self.pushes_applied += int(due.size)

    def noisy(self, obs: np.ndarray, env_ids: np.ndarray | None = None) -> np.ndarray:
        """The observation [B, D] with this episode's sensor noise (no latency); with `env_ids`,
        the rows of those worlds alone [len(env_ids), D] (noise drawn for them only)."""
        d = self.draws
        if env_ids is not None:
            obs = obs[env_ids]
        if not self.enabled or not (d.velocity_noise.any() or d.joint_noise.any()):
            return obs
        state = self.world.state()
        if env_ids is None:
            vel, joint = d.velocity_noise, d.joint_noise
        else:
            state = state.rows(env_ids)
            vel, joint = d.velocity_noise[env_ids], d.joint_noise[env_ids]
        return noisy_view(obs, state, self.world, self.rng, vel, joint, with_state=False)[0]

    def perceive(self, obs: np.ndarray, state: WorldState | None = None
                 ) -> tuple[np.ndarray, WorldState | None]:
        """(obs, state) as the controller sees them this step (noise, then latency). `state`
        may be None when only the observation is needed; a caller passes it always or never
        (the latency buffer delays what it was first given)."""
        if not self.enabled:
            return obs, state
        d = self.draws
        if d.velocity_noise.any() or d.joint_noise.any():
            wanted = state is not None
            obs, state = noisy_view(obs, state if wanted else self.world.state(), self.world,
                                    self.rng, d.velocity_noise, d.joint_noise, with_state=wanted)
        if self._latency.max_delay == 0:
            return obs, state
        if state is None:
            return self._latency(obs)[0], None
        return delayed(self._latency, obs, state)

    def state_dict(self) -> dict:
        return {"level": self.level, "draws": {k: v.copy() for k, v in vars(self.draws).items()},
                "next_push": self._next_push.copy(), "pushes_applied": self.pushes_applied,
                "latency": self._latency.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.level = float(state["level"])
        for k, v in state["draws"].items():
            getattr(self.draws, k)[...] = v
        self._next_push[:] = state["next_push"]
        self.pushes_applied = int(state["pushes_applied"])
        self._latency.load_state_dict(state["latency"])

    def log_dict(self, prefix: str = "randomization") -> dict[str, float]:
        """Level and the batch means of the current draws (for TensorBoard)."""
        d = self.draws
        return {f"{prefix}/level": self.level, f"{prefix}/friction": float(d.friction.mean()),
                f"{prefix}/payload_kg": float(d.payload_kg.mean()),
                f"{prefix}/mass_scale": float(d.mass_scale.mean()),
                f"{prefix}/motor_strength": float(d.motor_strength.mean()),
                f"{prefix}/velocity_noise": float(d.velocity_noise.mean()),
                f"{prefix}/latency_steps": float(d.latency_steps.mean()),
                f"{prefix}/pushes": float(self._take_pushes())}

    def _take_pushes(self) -> int:
        """Pushes applied since the last call (per-step logging)."""
        n, self.pushes_applied = self.pushes_applied, 0
        return n

