"""Throughput of the batched world against raw `mujoco.rollout` of the same physics."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import mujoco
import mujoco.rollout
import numpy as np

from .config import SimConfig
from .falls import FallCriteria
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
    ratio: float  # world / raw, physics steps per second, best of the repeats on each side
    ratio_min: float  # the spread of the per-repeat ratios (each repeat times both sides)
    ratio_max: float
    driver: str  # what chose the replayed controls ("hold": no balance)
    standing_fraction: float  # worlds still up at the end of the replayed steps

    def as_dict(self) -> dict:
        return asdict(self)


def _hold_action(world: MujocoWorld) -> np.ndarray:
    """Zero wheel-leg torques, arm held at its reset pose."""
    action = np.zeros((world.n_envs, 12))
    action[:, 6:] = world.qpos[:, world.state_index.arm_q]
    return action


def _drive(world: MujocoWorld, controller, control_steps: int) -> list[np.ndarray]:
    """Steps the world `control_steps` times with the actions `controller` (a
    sim.protocol.Controller, commanded to stand at the ready pose; None: hold) picks from its
    current state, and returns them."""
    if controller is not None:
        controller.reset(np.arange(world.n_envs), world.state())
    hold = _hold_action(world)
    actions = []
    for _ in range(control_steps):
        action = hold if controller is None else controller.act(world.observe(), world.state(),
                                                                world.commands)
        actions.append(np.asarray(action, dtype=float))
        world.step(actions[-1])
    return actions


def run(n_envs: int = 256, control_steps: int = 100, n_threads: int | None = None,
        seed: int = 0, repeats: int = 3, controller=None, driver: str = "hold") -> SimBenchmark:
    """The world stepping a fixed list of actions against raw `mujoco.rollout` of the controls
    it applied, from the same start: the actions `controller` took while it balanced the
    worlds (standing states; None: zero torques, a robot that does not balance). Each repeat
    times both sides back to back, so that machine noise hits both alike; the figures are the
    best of the repeats and the spread of the per-repeat ratios."""
    world = MujocoWorld(SimConfig(n_envs=n_envs, n_threads=n_threads, seed=seed))
    snapshot = world.state_dict()
    world.start_control_log()
    actions = _drive(world, controller, control_steps)
    standing = float(np.mean(~FallCriteria().fallen(world.signals())))
    start, controls = world.stop_control_log()
    dec = world.decimation
    raw_ctrl = np.ascontiguousarray(np.repeat(controls, dec, axis=1))
    raw_state = np.zeros((n_envs, dec * control_steps, world.nstate))
    raw_sens = np.zeros((n_envs, dec * control_steps, world.model.nsensordata))
    datas = [mujoco.MjData(world.model) for _ in range(world.n_threads)]
    best_world, best_raw, ratios = np.inf, np.inf, []
    with mujoco.rollout.Rollout(nthread=world.n_threads if world.n_threads > 1 else 0) as pool:
        for _ in range(repeats):
            world.load_state_dict(snapshot)
            t0 = time.perf_counter()
            for action in actions:
                world.step(action)
            t_world = time.perf_counter() - t0
            t0 = time.perf_counter()
            pool.rollout(world.physics_models, datas, start, raw_ctrl,
                         control_spec=mujoco.mjtState.mjSTATE_CTRL, skip_checks=True,
                         nstep=dec * control_steps, initial_warmstart=None, state=raw_state,
                         sensordata=raw_sens, chunk_size=None)
            t_raw = time.perf_counter() - t0
            best_world, best_raw = min(best_world, t_world), min(best_raw, t_raw)
            ratios.append(t_raw / t_world)
    world.close()
    physics = n_envs * control_steps * dec
    return SimBenchmark(
        n_envs=n_envs, n_threads=world.n_threads, control_steps=control_steps,
        physics_steps_per_control=dec,
        world_env_steps_per_s=n_envs * control_steps / best_world,
        world_physics_steps_per_s=physics / best_world,
        raw_physics_steps_per_s=physics / best_raw,
        ratio=best_raw / best_world, ratio_min=min(ratios), ratio_max=max(ratios),
        driver=driver if controller is not None else "hold", standing_fraction=standing,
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
