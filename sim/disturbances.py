"""Named disturbance cases for robustness tests: pushes, payload, friction, sensor noise, latency.

A `Disturbance` acts in three places of a protocol run (sim.protocol.run_protocol):
- `setup(world)`: physics changes that last the whole run (payload, ground friction);
- `before_step(t, world, rng)`: impulsive pushes on the base at given times;
- `Perception(disturbance)(obs, state, world, rng)`: what the controller sees: velocity and
  joint-angle noise and a latency of whole control steps (sim.perception).

Training draws the same kinds of disturbance per episode from ranges (sim.randomization), through
the same push and perception code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .perception import LatencyBuffer, delayed, noisy_view
from .registry import Registry
from .world import BatchedWorld, WorldState


def push_base(world: BatchedWorld, impulse: np.ndarray, angle: np.ndarray,
              env_ids: np.ndarray | None = None, extra_mass: np.ndarray | float = 0.0) -> None:
    """Horizontal impulse `impulse` [N s] on the base of the given worlds, in the world-frame
    direction `angle` [rad]; the speed change is impulse / (robot mass + extra_mass) [m/s]."""
    ids = np.arange(world.n_envs) if env_ids is None else np.asarray(env_ids, int)
    dv = np.asarray(impulse, float) / (world.total_mass + np.asarray(extra_mass, float))
    dv = np.broadcast_to(dv, (len(ids),))
    world.push(np.stack([dv * np.cos(angle), dv * np.sin(angle), np.zeros(len(ids))], -1), ids)


@dataclass(frozen=True)
class Disturbance:
    name: str = "nominal"
    push_impulse: float = 0.0  # [N s] horizontal impulse on the base, random direction per world
    push_times: tuple[float, ...] = (3.0,)  # [s] when pushes happen
    payload: float = 0.0  # [kg] point mass at the grasp point
    friction: float | None = None  # ground sliding friction (None: the model's 1.0)
    velocity_noise: float = 0.0  # [m/s, rad/s] std on every generalised velocity
    joint_noise: float = 0.0  # [rad] std on joint angles
    latency_steps: int = 0  # the controller acts on what was measured this many steps ago

    def setup(self, world: BatchedWorld) -> None:
        if self.payload > 0:
            world.set_payload(np.full(world.n_envs, self.payload))
        if self.friction is not None:
            world.set_friction(np.full(world.n_envs, self.friction))

    def before_step(self, t: int, world: BatchedWorld, rng: np.random.Generator) -> None:
        if self.push_impulse <= 0:
            return
        steps = {int(round(s / world.control_dt)) for s in self.push_times}
        if t in steps:
            angle = rng.uniform(-np.pi, np.pi, world.n_envs)
            push_base(world, np.full(world.n_envs, self.push_impulse), angle,
                      extra_mass=self.payload)

    @property
    def perturbs_perception(self) -> bool:
        return self.velocity_noise > 0 or self.joint_noise > 0 or self.latency_steps > 0


class Perception:
    """Applies a disturbance's sensor noise and latency to (obs, state) each step."""

    def __init__(self, disturbance: Disturbance):
        self.disturbance = disturbance
        self._latency: LatencyBuffer | None = None

    def __call__(self, obs: np.ndarray, state: WorldState, world: BatchedWorld,
                 rng: np.random.Generator) -> tuple[np.ndarray, WorldState]:
        d = self.disturbance
        if d.velocity_noise > 0 or d.joint_noise > 0:
            obs, state = noisy_view(obs, state, world, rng, d.velocity_noise, d.joint_noise)
        if d.latency_steps <= 0:
            return obs, state
        if self._latency is None:
            self._latency = LatencyBuffer(len(obs), d.latency_steps)
            self._latency.set_delay(d.latency_steps)
        return delayed(self._latency, obs, state)


NOMINAL = Disturbance()

# The named cases: the robustness suite shared by the hybrid evaluation and the experiments,
# and whatever `register_disturbance` adds.
DISTURBANCE_CASES: Registry[Disturbance] = Registry("disturbance")


def register_disturbance(case: Disturbance, replace: bool = False) -> Disturbance:
    """Name `case` (by its `name`) for `-d/--disturbance` and the experiments' configs."""
    return DISTURBANCE_CASES.register(case.name, case, replace=replace)


for _case in (
    NOMINAL,
    # impulses of 5-20 N s change the 13.7 kg robot's speed by 0.36-1.46 m/s
    Disturbance("push_5Ns", push_impulse=5.0),
    Disturbance("push_10Ns", push_impulse=10.0),
    # where the WBC starts to fall (0 % at 10 N s, a third of the episodes at 15 N s)
    Disturbance("push_12.5Ns", push_impulse=12.5),
    Disturbance("push_15Ns", push_impulse=15.0),
    Disturbance("push_20Ns", push_impulse=20.0),
    Disturbance("payload_1kg", payload=1.0),
    Disturbance("payload_1.5kg", payload=1.5),
    Disturbance("friction_0.5", friction=0.5),
    Disturbance("friction_0.3", friction=0.3),
    Disturbance("sensor_noise", velocity_noise=0.05, joint_noise=0.005),
    Disturbance("latency_1step", latency_steps=1),
    Disturbance("latency_2steps", latency_steps=2),
    # several at once: an untold load on slippery ground, noisy sensors, late, and a push
    Disturbance("combined", push_impulse=10.0, payload=1.0, friction=0.5,
                velocity_noise=0.05, joint_noise=0.005, latency_steps=1),
):
    register_disturbance(_case)


# `key=value` spellings of a custom case, e.g. "push=11,payload=1.2,latency=1"
_CUSTOM_KEYS: dict[str, tuple[str, type]] = {
    "push": ("push_impulse", float),  # [N s]
    "payload": ("payload", float),  # [kg]
    "friction": ("friction", float),
    "velocity_noise": ("velocity_noise", float),  # [m/s, rad/s]
    "joint_noise": ("joint_noise", float),  # [rad]
    "latency": ("latency_steps", int),  # [control steps]
    "at": ("push_times", float),  # [s] when the push comes (default 3 s)
}


def _custom(spec: str) -> Disturbance:
    values: dict[str, float | int] = {}
    for part in spec.split(","):
        key, sep, raw = part.partition("=")
        key = key.strip()
        if not sep or key not in _CUSTOM_KEYS:
            raise KeyError(f"disturbance {spec!r}: {part!r} is not key=value with a key of "
                           f"{', '.join(_CUSTOM_KEYS)}")
        field, kind = _CUSTOM_KEYS[key]
        try:
            value = kind(raw)
        except ValueError:
            raise KeyError(f"disturbance {spec!r}: {key} wants a {kind.__name__}, got {raw!r}") from None
        if not np.isfinite(value) or value < 0 or (key == "friction" and value == 0):
            raise KeyError(f"disturbance {spec!r}: {key} must be a finite number >= 0"
                           f"{' (and > 0)' if key == 'friction' else ''}, got {raw!r}")
        values[field] = (value,) if field == "push_times" else value
    return Disturbance(spec, **values)


def disturbance(name: str) -> Disturbance:
    """A named case of DISTURBANCE_CASES, or a custom one written as comma-separated key=value
    pairs (keys: push [N s], at [s] (when it comes), payload [kg], friction, velocity_noise
    [m/s], joint_noise [rad], latency [steps]; e.g. "push=11,payload=1.2")."""
    if name in DISTURBANCE_CASES:
        return DISTURBANCE_CASES[name]
    if "=" in name:
        return _custom(name)
    raise KeyError(f"unknown disturbance {name!r}; known: {', '.join(DISTURBANCE_CASES)}, or "
                   f"key=value pairs such as 'push=11,payload=1.2'")
