"""Throughput of the batched world against raw `mujoco.rollout` of the same physics."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import mujoco
import mujoco.rollout
import numpy as np

from .config import SimConfig
from .mujoco_world import MujocoWorld


@dataclass(frozen=True)
class SimBenchmark:
    n_envs: int
    n_threads: int
    control_steps: int
    physics_steps_per_control: int
    world_env_steps_per_s: float  # control steps x envs per second, observation included
    world_physics_steps_per_s: float
    raw_physics_steps_per_s: float  # one mujoco.rollout call, same model/threads/steps
    ratio: float  # world / raw, physics steps per second

    def as_dict(self) -> dict:
        return asdict(self)


def _hold_action(world: MujocoWorld) -> np.ndarray:
    """Zero wheel-leg torques, arm held at its reset pose: the same control in both runs."""
    action = np.zeros((world.n_envs, 12))
    action[:, 6:] = world.qpos[:, world.state_index.arm_q]
    return action


def run(n_envs: int = 256, control_steps: int = 100, n_threads: int | None = None,
        seed: int = 0, repeats: int = 3) -> SimBenchmark:
    """Best of `repeats` for each side, interleaved so that machine noise hits both alike."""
    world = MujocoWorld(SimConfig(n_envs=n_envs, n_threads=n_threads, seed=seed))
    snapshot = world.state_dict()
    initial = snapshot["state"]
    action = _hold_action(world)
    dec = world.decimation
    ctrl = snapshot["ctrl"]
    raw_ctrl = np.ascontiguousarray(np.repeat(ctrl[:, :1], dec * control_steps, axis=1))
    raw_state = np.zeros((n_envs, dec * control_steps, world.nstate))
    raw_sens = np.zeros((n_envs, dec * control_steps, world.model.nsensordata))
    datas = [mujoco.MjData(world.model) for _ in range(world.n_threads)]
    models = [world.model] * n_envs
    best_world, best_raw = np.inf, np.inf
    with mujoco.rollout.Rollout(nthread=world.n_threads if world.n_threads > 1 else 0) as pool:
        for _ in range(repeats):
            world.load_state_dict(snapshot)
            t0 = time.perf_counter()
            for _ in range(control_steps):
                world.step(action)
            best_world = min(best_world, time.perf_counter() - t0)
            t0 = time.perf_counter()
            pool.rollout(models, datas, initial, raw_ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL,
                         skip_checks=True, nstep=dec * control_steps, initial_warmstart=None,
                         state=raw_state, sensordata=raw_sens, chunk_size=None)
            best_raw = min(best_raw, time.perf_counter() - t0)
    world.close()
    physics = n_envs * control_steps * dec
    return SimBenchmark(
        n_envs=n_envs, n_threads=world.n_threads, control_steps=control_steps,
        physics_steps_per_control=dec,
        world_env_steps_per_s=n_envs * control_steps / best_world,
        world_physics_steps_per_s=physics / best_world,
        raw_physics_steps_per_s=physics / best_raw,
        ratio=best_raw / best_world,
    )


def replay_seconds(world: MujocoWorld, start: np.ndarray, controls: np.ndarray) -> float:
    """Wall time of one raw `mujoco.rollout` call that replays logged controls [B, T, nu] (each
    held for the world's decimation) from `start` on the world's own models and thread count:
    the physics-only cost of what the world stepped."""
    dec = world.decimation
    ctrl = np.ascontiguousarray(np.repeat(controls, dec, axis=1))
    n, T = ctrl.shape[:2]
    state = np.zeros((n, T, world.nstate))
    sens = np.zeros((n, T, world.model.nsensordata))
    datas = [mujoco.MjData(world.model) for _ in range(world.n_threads)]
    with mujoco.rollout.Rollout(nthread=world.n_threads if world.n_threads > 1 else 0) as pool:
        t0 = time.perf_counter()
        pool.rollout(world.physics_models, datas, start, ctrl,
                     control_spec=mujoco.mjtState.mjSTATE_CTRL, skip_checks=True, nstep=T,
                     initial_warmstart=None, state=state, sensordata=sens, chunk_size=None)
        return time.perf_counter() - t0
