"""Named disturbance cases for robustness tests: pushes, payload, friction, sensor noise, latency.

A `Disturbance` acts in three places of a protocol run (sim.protocol.run_protocol):
- `setup(world)`: physics changes that last the whole run (payload, ground friction);
- `before_step(t, world, rng)`: impulsive pushes on the base at given times;
- `perceive(obs, state, world, rng)`: what the controller sees: velocity and joint-angle noise in
  the MuJoCo state space, mapped consistently into the observation and the Pinocchio state, and
  a latency of whole control steps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from .layout import OBS_SLICES
from .world import BatchedWorld, WorldState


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
            mass = getattr(world, "total_mass", 13.7) + self.payload
            angle = rng.uniform(-np.pi, np.pi, world.n_envs)
            dv = self.push_impulse / mass
            world.push(np.stack([dv * np.cos(angle), dv * np.sin(angle),
                                 np.zeros(world.n_envs)], -1))

    @property
    def perturbs_perception(self) -> bool:
        return self.velocity_noise > 0 or self.joint_noise > 0 or self.latency_steps > 0


@dataclass
class Perception:
    """Applies a disturbance's sensor noise and latency to (obs, state) each step."""

    disturbance: Disturbance
    history: deque = field(default_factory=deque)

    def __call__(self, obs: np.ndarray, state: WorldState, world: BatchedWorld,
                 rng: np.random.Generator) -> tuple[np.ndarray, WorldState]:
        d = self.disturbance
        if d.velocity_noise > 0 or d.joint_noise > 0:
            obs, state = _noisy(obs, state, world, rng, d.velocity_noise, d.joint_noise)
        if d.latency_steps <= 0:
            return obs, state
        self.history.append((obs, state))
        while len(self.history) > d.latency_steps + 1:
            self.history.popleft()
        return self.history[0]


def _noisy(obs, state, world, rng, vel_std: float, joint_std: float):
    """Noise drawn in MuJoCo's qvel / joint space, mapped into both views alike."""
    mapping = world.mapping
    index = world.state_index
    B, nv = state.qvel.shape
    qvel = state.qvel + vel_std * rng.standard_normal((B, nv))
    qpos = state.qpos.copy()
    joints = np.concatenate([index.leg_q, index.arm_q])
    qpos[:, joints] += joint_std * rng.standard_normal((B, len(joints)))
    noisy_state = replace(state, qpos=qpos, qvel=qvel, q=mapping.q_mj_to_pin(qpos),
                          v=mapping.v_mj_to_pin(qpos, qvel))
    obs = obs.copy()
    rot = mapping.base_rotation(qpos)
    s = OBS_SLICES
    obs[:, s["base_lin_vel_body"]] = np.einsum("bji,bj->bi", rot, qvel[:, 0:3])
    obs[:, s["base_ang_vel_body"]] = qvel[:, 3:6]
    obs[:, s["leg_q"]] = qpos[:, index.leg_q]
    obs[:, s["leg_qd"]] = qvel[:, index.leg_v]
    obs[:, s["wheel_qd"]] = qvel[:, index.wheel_v]
    obs[:, s["arm_q"]] = qpos[:, index.arm_q]
    obs[:, s["arm_qd"]] = qvel[:, index.arm_v]
    return obs, noisy_state


NOMINAL = Disturbance()

# The robustness suite shared by the hybrid evaluation and the experiments (issue 5 and 6).
DISTURBANCE_CASES: dict[str, Disturbance] = {
    "nominal": NOMINAL,
    # impulses of 5-20 N s change the 13.7 kg robot's speed by 0.36-1.46 m/s
    "push_5Ns": Disturbance("push_5Ns", push_impulse=5.0),
    "push_10Ns": Disturbance("push_10Ns", push_impulse=10.0),
    "push_15Ns": Disturbance("push_15Ns", push_impulse=15.0),
    "push_20Ns": Disturbance("push_20Ns", push_impulse=20.0),
    "payload_1kg": Disturbance("payload_1kg", payload=1.0),
    "payload_1.5kg": Disturbance("payload_1.5kg", payload=1.5),
    "friction_0.5": Disturbance("friction_0.5", friction=0.5),
    "friction_0.3": Disturbance("friction_0.3", friction=0.3),
    "sensor_noise": Disturbance("sensor_noise", velocity_noise=0.05, joint_noise=0.005),
    "latency_1step": Disturbance("latency_1step", latency_steps=1),
}


def disturbance(name: str) -> Disturbance:
    try:
        return DISTURBANCE_CASES[name]
    except KeyError:
        raise KeyError(f"unknown disturbance {name!r}; known: {', '.join(DISTURBANCE_CASES)}") from None
