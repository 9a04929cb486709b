"""What a controller perceives of a world: sensor noise and latency, per world.

Both the named robustness cases (sim.disturbances) and the per-episode domain randomisation of
training (sim.randomization) perturb perception through these two pieces, so an evaluated case
and a trained-on draw mean the same thing.

- `noisy_view`: Gaussian noise drawn in MuJoCo's generalised-velocity and joint-angle space and
  mapped consistently into the observation and the Pinocchio state, so a model-based
  controller (reads the state) and a policy (reads the observation) see the same noisy robot.
- `LatencyBuffer`: the controller acts on what was measured `delay` whole control steps ago,
  with a delay per world.
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from .layout import OBS_SLICES
from .world import BatchedWorld, WorldState


def noisy_view(obs: np.ndarray, state: WorldState, world: BatchedWorld, rng: np.random.Generator,
               vel_std: float | np.ndarray, joint_std: float | np.ndarray,
               with_state: bool = True) -> tuple[np.ndarray, WorldState | None]:
    """(obs, state) with noise of std `vel_std` [m/s, rad/s] on every generalised velocity and
    `joint_std` [rad] on leg and arm joint angles; a std is a float or one per world [B].
    with_state False skips the noisy Pinocchio state (None in its place): a policy needs only
    the observation."""
    mapping, index = world.mapping, world.state_index
    B, nv = state.qvel.shape
    vel_std = np.broadcast_to(np.asarray(vel_std, float), (B,))[:, None]
    joint_std = np.broadcast_to(np.asarray(joint_std, float), (B,))[:, None]
    qvel = state.qvel + vel_std * rng.standard_normal((B, nv))
    qpos = state.qpos.copy()
    joints = np.concatenate([index.leg_q, index.arm_q])
    qpos[:, joints] += joint_std * rng.standard_normal((B, len(joints)))
    noisy_state = (replace(state, qpos=qpos, qvel=qvel, q=mapping.q_mj_to_pin(qpos),
                           v=mapping.v_mj_to_pin(qpos, qvel)) if with_state else None)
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


def delayed(buffer: LatencyBuffer, obs: np.ndarray, state: WorldState
            ) -> tuple[np.ndarray, WorldState]:
    """(obs, state) through a latency buffer, every field of the state delayed alike."""
    obs, *rest = buffer(obs, *(getattr(state, f.name) for f in fields(WorldState)))
    return obs, WorldState(*rest)


class LatencyBuffer:
    """Per-world delay of a tuple of batched arrays [B, ...] by whole steps.

    Each `__call__` stores this step's arrays and returns, per world b, the arrays stored
    `delay[b]` calls ago. A world that was `reset` (or a buffer that has seen fewer calls than the
    delay) returns its oldest stored value, so no world ever sees another episode's data.
    """

    def __init__(self, n_envs: int, max_delay: int):
        if max_delay < 0:
            raise ValueError(f"latency must be >= 0 steps, got {max_delay}")
        self.n_envs, self.max_delay = n_envs, int(max_delay)
        self.delay = np.zeros(n_envs, dtype=int)
        self._history: list[np.ndarray] | None = None  # per array: [max_delay + 1, B, ...]
        self._fresh = np.ones(n_envs, dtype=bool)  # no call stored since the world's reset
        self._head = 0

    def set_delay(self, delay: np.ndarray | int, env_ids: np.ndarray | None = None) -> None:
        ids = np.arange(self.n_envs) if env_ids is None else np.asarray(env_ids, int)
        delay = np.broadcast_to(np.asarray(delay, int), (len(ids),))
        if (delay < 0).any() or (delay > self.max_delay).any():
            raise ValueError(f"delays must lie in [0, {self.max_delay}] steps")
        self.delay[ids] = delay

    def reset(self, env_ids: np.ndarray) -> None:
        """The given worlds start afresh: their next call fills their history."""
        self._fresh[np.asarray(env_ids, int)] = True

    def __call__(self, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        if self.max_delay == 0:
            return arrays
        depth = self.max_delay + 1
        if self._history is None:
            self._history = [np.repeat(np.asarray(a)[None], depth, 0) for a in arrays]
        self._head = (self._head + 1) % depth
        fresh = self._fresh
        for h, a in zip(self._history, arrays):
            h[self._head] = a
            if fresh.any():  # a world's first call after reset fills its whole history
                h[:, fresh] = np.asarray(a)[fresh]
        self._fresh = np.zeros(self.n_envs, dtype=bool)
        slot = (self._head - self.delay) % depth
        rows = np.arange(self.n_envs)
        return tuple(h[slot, rows] for h in self._history)

    def state_dict(self) -> dict:
        return {"delay": self.delay.copy(), "fresh": self._fresh.copy(), "head": self._head,
                "history": None if self._history is None else [h.copy() for h in self._history]}

    def load_state_dict(self, state: dict) -> None:
        self.delay[:], self._fresh[:] = state["delay"], state["fresh"]
        self._head = int(state["head"])
        hist = state["history"]
        self._history = None if hist is None else [np.array(h) for h in hist]
