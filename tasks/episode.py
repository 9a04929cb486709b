"""One seeded episode of a task in a fresh one-world scene, and the failure causes every task
shares.

A task supplies its scene's model, an operator for the world (`tasks.operator`), how the
operator reads the world, the task's own success test and the figure of progress it reports
(e.g. the widest the door opened). Failures, first come: fell (sim.falls), constraint tripped
(an arm link, fingers excepted, pressed on with more than `max_arm_contact_force`: the arm
rammed the object or its surroundings), dropped (the grasp point left the held object's point
by more than `drop_distance` while the operator meant to hold it), timed out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from wlm.sim.config import ResetConfig, SimConfig
from wlm.sim.disturbances import NOMINAL, Disturbance, Perception
from wlm.sim.falls import FallCriteria
from wlm.sim.protocol import Controller
from wlm.sim.world import BatchedWorld

OUTCOMES = ("success", "fell", "constraint_tripped", "dropped", "timed_out")


@dataclass(frozen=True)
class TaskCriteria:
    time_limit: float = 20.0  # [s]
    drop_distance: float = 0.04  # [m] grasp point to the held object's point: dropped
    max_arm_contact_force: float = 40.0  # [N] on any arm link (fingers excepted)
    falls: FallCriteria = field(default_factory=FallCriteria)


def failure(world: BatchedWorld, criteria: TaskCriteria, t: float,
            held_point: np.ndarray | None, i: int = 0) -> str | None:
    """The cause of a failure at this step, or None. `held_point` [3] (world) [m]: where the
    grasp point should be while the operator holds an object (None: it holds nothing)."""
    sig = world.signals()
    if criteria.falls.fallen(sig)[i]:
        return "fell"
    if np.linalg.norm(sig.arm_contact_force[i], axis=-1).max() > criteria.max_arm_contact_force:
        return "constraint_tripped"
    if held_point is not None:
        if np.linalg.norm(sig.gripper_pos_world[i] - held_point) > criteria.drop_distance:
            return "dropped"
    if t >= criteria.time_limit:
        return "timed_out"
    return None


@dataclass
class EpisodeResult:
    outcome: str  # one of OUTCOMES
    time: float  # [s] sim time at the end
    peak: float  # the task's progress figure at its best (door: hinge [rad]; fan: knob [rad])
    phases: dict[str, float]  # phase name -> sim time [s] it began


def run_episode(controller: Controller, model, make_operator: Callable,
                read: Callable, judge: Callable, progress: Callable, seed: int = 0,
                on_step=None, disturbance: Disturbance = NOMINAL,
                on_reset: Callable | None = None) -> EpisodeResult:
    """One episode: `make_operator(world)` builds the operator once the world is reset,
    `read(world, t)` is what it sees each step, `judge(world, t, operator)` the outcome after
    the step (None: go on), `progress(world)` the figure whose peak is reported,
    `on_reset(world)` runs once the world is reset (before the controller's reset and the first
    step) and `on_step(world, operator)` after each step (recorders). The robot starts at the
    origin facing +x (yaw within +-0.05 rad). `disturbance` acts as in the paper's test
    (sim.disturbances): its payload and friction from the start, its pushes at its times, its
    noise and latency on what the controller sees (the operator reads the scene as it is)."""
    from wlm.sim.mujoco_world import MujocoWorld

    sim = SimConfig(n_envs=1, n_threads=1, seed=seed, reset=ResetConfig(yaw_range=0.05))
    with MujocoWorld(sim, model=model) as world:
        disturbance.setup(world)
        world.reset()
        op = make_operator(world)
        if on_reset is not None:
            on_reset(world)
        controller.reset(np.arange(1), world.state())
        perceive = Perception(disturbance)
        rng = np.random.default_rng(seed + 7)
        phases: dict[str, float] = {}
        t, k, peak, end = 0.0, 0, -np.inf, None
        while end is None:
            cmd = op(read(world, t))
            phases.setdefault(op.phase_name, t)
            world.set_commands(cmd.vector[None])
            world.set_gripper(np.array([cmd.gripper]))
            disturbance.before_step(k, world, rng)
            obs, state = world.observe(), world.state()
            if disturbance.perturbs_perception:
                obs, state = perceive(obs, state, world, rng)
            action = controller.act(obs, state, cmd.vector[None])
            world.step(action)
            k += 1
            t += world.control_dt
            peak = max(peak, float(progress(world)))
            if on_step is not None:
                on_step(world, op)
            end = judge(world, t, op)
        return EpisodeResult(end, t, peak, phases)


@dataclass(frozen=True)
class HeldPart:
    """The articulated part a task turns: its joint (the progress figure [rad]), the scene sensor
    of the point the grasp point must stay at while held, and the operator's phases that hold it."""

    joint: str
    grip_sensor: str
    holding_phases: tuple[str, ...]


def run_part_episode(controller: Controller, model, make_operator: Callable, read: Callable,
                     part: HeldPart, criteria: TaskCriteria,
                     succeeded: Callable[[BatchedWorld], bool], seed: int = 0,
                     on_step=None, disturbance: Disturbance = NOMINAL,
                     on_reset: Callable | None = None) -> EpisodeResult:
    """`run_episode` for a task that turns `part`: success once `succeeded(world)`, otherwise
    the shared failures, with the part's grip point held in its holding phases."""

    def judge(world: BatchedWorld, t: float, op) -> str | None:
        if succeeded(world):
            return "success"
        holding = op.phase_name in part.holding_phases
        return failure(world, criteria, t, world.scene_sensor(part.grip_sensor)[0] if holding
                       else None)

    return run_episode(controller, model, make_operator, read, judge,
                       lambda world: world.object_qpos(part.joint)[0], seed, on_step,
                       disturbance, on_reset)


def half_width(world) -> float:
    """[m] half the robot's width over its wheels."""
    p = world.spec.params
    return p.hip_xyz[1] + p.wheel_offset_y + 0.5 * p.wheel_width
