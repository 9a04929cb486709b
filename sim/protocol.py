"""The paper's simulation test, for any controller: velocity cases and moving gripper targets.

Cases vx/wz = (0.5, 0), (0, 0.5), (0.5, 0.5) [m/s, rad/s]. Gripper targets start uniform in a
[0.25 x 0.2 x 0.35] m box centred at [0.25, 0, 0.15] m (arm frame, sim.layout) and random-walk in
it with a small step; every `retarget_period` seconds a fresh target is drawn in the box, and the
time to converge to it is measured. 500 steps at 50 Hz; repetitions are configurable (the paper
repeats 2024 times). World k runs case k % n_cases.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from tqdm import tqdm

from .disturbances import NOMINAL, Disturbance, Perception
from .falls import FallCriteria
from .layout import TEST_BOX_CENTER, TEST_BOX_SIZE
from .rollout import (CommandSchedule, OrientationDraws, Rollout, TargetGenerator, control_steps,
                      orientation_generator)
from .world import BatchedWorld, WorldState


@dataclass(frozen=True)
class ProtocolConfig:
    cases: tuple[tuple[float, float], ...] = ((0.5, 0.0), (0.0, 0.5), (0.5, 0.5))
    steps: int = 500  # control steps (50 Hz)
    repetitions: int = 4  # worlds per case
    box_center: tuple[float, float, float] = TEST_BOX_CENTER  # [m] arm frame
    box_size: tuple[float, float, float] = TEST_BOX_SIZE  # [m] full extents
    walk_step: float = 0.002  # [m] std of the per-step random walk of the target
    retarget_period: float = 2.5  # [s] a fresh target every this long
    seed: int = 0
    falls: FallCriteria = field(default_factory=FallCriteria)
    # gripper orientation commands drawn with each fresh target (None: the ready pose's
    # orientation throughout, the paper's test)
    orientations: OrientationDraws | None = None

    @property
    def n_envs(self) -> int:
        return len(self.cases) * self.repetitions

    def with_box_scaled(self, scale: float) -> "ProtocolConfig":
        """The same protocol with the test box scaled by `scale` about its centre (training on a
        box larger than the test's puts the test's faces and corners inside the training data)."""
        if not scale > 0:
            raise ValueError(f"box scale must be > 0, got {scale}")
        return replace(self, box_size=tuple(scale * s for s in self.box_size))

    def with_box_far_x(self, far_x: float | None) -> "ProtocolConfig":
        """The same protocol with the box's far face moved out to arm-frame x = `far_x` [m], its
        near face kept (None: unchanged). The tasks grasp up to 0.57 m ahead of the arm mount,
        beyond the test box's 0.375 m."""
        if far_x is None:
            return self
        lo, hi = self.box_bounds()
        if not far_x > lo[0]:
            raise ValueError(f"box far face x = {far_x} m must lie beyond its near face "
                             f"{lo[0]:.3f} m")
        hi[0] = far_x
        return replace(self, box_center=tuple(0.5 * (lo + hi)), box_size=tuple(hi - lo))

    def box_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners [3] [m] of the target box (arm frame)."""
        half = 0.5 * np.asarray(self.box_size, float)
        return np.asarray(self.box_center, float) - half, np.asarray(self.box_center, float) + half

    def targets(self, n: int, rng: np.random.Generator) -> TargetGenerator:
        """The gripper targets of `n` worlds in this protocol's box."""
        return TargetGenerator(self.box_center, self.box_size, self.walk_step, n, rng)

    def retarget_steps(self, control_dt: float) -> int:
        """Control steps between fresh targets."""
        return control_steps(self.retarget_period, control_dt)


class Controller(Protocol):
    """Anything that maps the batch's observation and state to a [B, 12] action."""

    def reset(self, env_ids: np.ndarray, state: WorldState) -> None: ...

    def act(self, obs: np.ndarray, state: WorldState, commands: np.ndarray) -> np.ndarray: ...


@dataclass
class Trace:
    """Per-step records of a protocol run, [T, B, ...]."""

    obs: np.ndarray
    action: np.ndarray
    commands: np.ndarray
    fallen: np.ndarray  # [T, B] fallen at or before this step
    retarget: np.ndarray  # [T, B] a fresh target was drawn at this step
    arm_torque: np.ndarray  # [T, B, 6]
    applied_torque: np.ndarray  # [T, B, 6]
    arm_contact_force: np.ndarray  # [T, B, n_links, 3]
    base_com_world: np.ndarray
    arm_com_world: np.ndarray
    gripper_rot_world: np.ndarray  # [T, B, 3, 3]
    base_yaw: np.ndarray  # [T, B]
    base_vel_yaw: np.ndarray  # [T, B, 3] base linear velocity in the yaw frame [m/s]
    yaw_rate: np.ndarray  # [T, B] world-z angular velocity of the base [rad/s]
    control_time: np.ndarray  # [T] seconds per act() call for the whole batch
    case: np.ndarray  # [B] case index
    control_dt: float
    controller_stats: dict = field(default_factory=dict)


def run_protocol(world: BatchedWorld, controller: Controller, cfg: ProtocolConfig | None = None,
                 progress: bool = False, disturbance: Disturbance = NOMINAL) -> Trace:
    cfg = cfg or ProtocolConfig()
    B = world.n_envs
    if B != cfg.n_envs:
        raise ValueError(f"the protocol runs {len(cfg.cases)} cases x {cfg.repetitions} repetitions "
                         f"= {cfg.n_envs} worlds; the world has {B}")
    rng = np.random.default_rng(cfg.seed)
    case = np.arange(B) % len(cfg.cases)
    vel = np.array(cfg.cases)[case]
    schedule = CommandSchedule(cfg.targets(B, rng), cfg.retarget_steps(world.control_dt),
                               velocities=lambda ids: (vel[ids, 0], vel[ids, 1]),
                               orientations=orientation_generator(cfg.orientations, world, rng))
    disturbance.setup(world)
    roll = Rollout(world, schedule, cfg.falls)
    roll.start()
    controller.reset(np.arange(B), world.state())
    perceive = Perception(disturbance)
    push_rng = np.random.default_rng(cfg.seed + 7)
    rec: dict[str, list] = {k: [] for k in Trace.__dataclass_fields__ if k not in
                            ("case", "control_dt", "controller_stats", "control_time")}
    times = []
    for t in tqdm(range(cfg.steps), disable=not progress, desc="protocol", unit="step"):
        commands, retarget = roll.advance_commands()
        disturbance.before_step(t, world, push_rng)
        obs, state = world.observe(), world.state()
        if disturbance.perturbs_perception:
            obs, state = perceive(obs, state, world, push_rng)
        t0 = time.perf_counter()
        action = controller.act(obs, state, commands)
        times.append(time.perf_counter() - t0)
        step = roll.step(action)
        sig = step.signals
        for key, value in (("obs", step.obs), ("action", action), ("commands", commands),
                           ("fallen", roll.fallen.copy()), ("retarget", retarget),
                           ("arm_torque", sig.arm_torque), ("applied_torque", sig.applied_torque),
                           ("arm_contact_force", sig.arm_contact_force),
                           ("base_com_world", sig.base_com_world),
                           ("arm_com_world", sig.arm_com_world),
                           ("gripper_rot_world", sig.gripper_rot_world), ("base_yaw", sig.base_yaw),
                           ("base_vel_yaw", sig.base_vel_yaw), ("yaw_rate", sig.yaw_rate)):
            rec[key].append(np.asarray(value))
    stats = controller.stats() if hasattr(controller, "stats") else {}
    return Trace(**{k: np.stack(v) for k, v in rec.items()}, control_time=np.array(times),
                 case=case, control_dt=world.control_dt, controller_stats=stats)
