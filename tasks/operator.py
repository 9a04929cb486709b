"""The scripted operator of a task: a phase machine that issues teleop's command vector.

What every task's operator shares: the reading of the robot at one step, the command it issues
(sim.layout's command vector: vx [m/s], wz [rad/s], the gripper target in the arm frame [m] and
its rotation vector in the yaw frame [rad], plus the gripper opening in [0, 1]), the phase base
class, the drive to a spot in front of an object, and the slews that bound how fast targets move.
A task subclasses `Reading` with its objects' joint angles and `PhaseOperator` with its phases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from wlm.sim.layout import CMD_DIM, CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ
from wlm.sim.observation import world_to_arm_frame, yaw_matrix
from wlm.sim.world import BatchedWorld


@dataclass(frozen=True)
class ApproachConfig:
    """Gains and thresholds of driving up to an object and reaching for it."""

    # [m] arm-frame x of the grasp point when the robot stops: the wrist sits 0.15 m behind it,
    # and much closer in the elbow folds onto its limit
    standoff: float = 0.38
    approach_speed: float = 0.3  # [m/s] at most
    approach_gain: float = 1.2  # [1/s] vx per metre to go
    heading_gain: float = 1.5  # [1/s] wz per radian of heading error
    lateral_gain: float = 3.0  # [rad/m] heading offset per metre of lateral error, while far
    yaw_rate_max: float = 0.4  # [rad/s]
    arrive_tolerance: float = 0.03  # [m] along the object's normal
    arrive_speed: float = 0.05  # [m/s] settled
    arrive_heading: float = 0.05  # [rad] facing the object
    target_speed: float = 0.25  # [m/s] slew of the gripper target
    reach_tolerance: float = 0.015  # [m] gripper to target before the next step
    reach_turn_tolerance: float = 0.15  # [rad] gripper to target orientation, likewise
    turn_speed: float = 1.0  # [rad/s] slew of the gripper target's orientation
    reach_timeout: float = 3.0  # [s] each reach step moves on after this even if not there
    grasp_time: float = 0.6  # [s] fingers closing


@dataclass
class Reading:
    """What the operator sees of the robot at one step (one world)."""

    t: float  # [s] since the episode start
    base_pos: np.ndarray  # [3] world
    base_yaw: float  # [rad]
    forward_speed: float  # [m/s] yaw frame x
    gripper_pos_arm: np.ndarray  # [3] arm frame
    gripper_rot: np.ndarray  # [3, 3] grasp frame to world


def robot_reading(world: BatchedWorld, t: float, i: int = 0) -> dict:
    """The robot's part of a `Reading` of world i, as keyword arguments."""
    sig = world.signals()
    return dict(t=t, base_pos=sig.base_pos_world[i].copy(), base_yaw=float(sig.base_yaw[i]),
                forward_speed=float(sig.base_vel_yaw[i, 0]),
                gripper_pos_arm=sig.gripper_pos_arm[i].copy(),
                gripper_rot=sig.gripper_rot_world[i].copy())


@dataclass
class Command:
    vector: np.ndarray  # [CMD_DIM]
    gripper: float  # opening in [0, 1]


class Phase:
    """One phase: `step` returns the command and the name of the next phase (None: stay)."""

    name = ""

    def __init__(self, op):
        self.op, self.start = op, None

    def begin(self, r: Reading) -> None:
        self.start = r.t

    def elapsed(self, r: Reading) -> float:
        return r.t - self.start

    def step(self, r: Reading) -> tuple[Command, str | None]:
        raise NotImplementedError


class HandPhase(Phase):
    """A phase that moves the commanded hand (target in the arm frame, orientation in the world
    frame) from where the gripper is at its start, at the bounded slew rates of the config."""

    def begin(self, r: Reading) -> None:
        super().begin(r)
        self.target = r.gripper_pos_arm.copy()
        self.rotation = Rotation.from_matrix(r.gripper_rot)  # commanded, world frame

    def slew_hand(self, goal_arm: np.ndarray, R_goal: np.ndarray, speed: float | None = None
                  ) -> None:
        """One step towards `goal_arm` [m] (at `speed` [m/s], default the config's) and the
        world-frame gripper rotation `R_goal`."""
        op, c = self.op, self.op.cfg
        self.target = slew(self.target, goal_arm, (c.target_speed if speed is None else speed)
                           * op.dt)
        self.rotation = turn_towards(self.rotation, Rotation.from_matrix(R_goal),
                                     c.turn_speed * op.dt)


class WaypointReach(HandPhase):
    """Three waypoints to a grasp, so that the fingers never sweep through the object: the
    pre-grasp point (`pregrasp_distance` back along the grasp frame's approach axis, z) at the
    starting height, the pre-grasp point, then in along the approach axis to `final_depth` past
    the grasp point. A task gives `grasp(r) -> (grasp point [m] world, grasp frame R world)`,
    which may depend on `self.stage`."""

    name = "reach"
    final_depth = 0.0  # [m] past the grasp point along the approach axis

    def begin(self, r: Reading) -> None:
        super().begin(r)
        self.stage, self.stage_start = 0, r.t
        self.start_z = float(r.gripper_pos_arm[2])

    def grasp(self, r: Reading) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def step(self, r: Reading) -> tuple[Command, str | None]:
        op, c = self.op, self.op.cfg
        p, R_goal = self.grasp(r)
        depth = -c.pregrasp_distance if self.stage < 2 else self.final_depth
        goal = op.to_arm(p + depth * R_goal[:, 2], r)
        if self.stage == 0:
            goal[2] = self.start_z
        self.slew_hand(goal, R_goal)
        err = float(np.linalg.norm(r.gripper_pos_arm - goal))
        turn = Rotation.from_matrix(R_goal.T @ r.gripper_rot).magnitude()
        _, vx, wz = op.to_stop(r)
        cmd = op.command(vx, wz, self.target, op.rotvec(self.rotation.as_matrix(), r), 1.0)
        # the last step needs only the position: the orientation was settled before, and the
        # object's contact can hold it a little off
        there = err < c.reach_tolerance and (turn < c.reach_turn_tolerance or self.stage == 2)
        if there or r.t - self.stage_start > c.reach_timeout:
            if self.stage == 2:
                return cmd, "grasp"
            self.stage, self.stage_start = self.stage + 1, r.t
        return cmd, None


def wrap(angle: float) -> float:
    return float((angle + math.pi) % (2 * math.pi) - math.pi)


def rot2(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def turn_towards(current: Rotation, goal: Rotation, step: float) -> Rotation:
    """`current` turned towards `goal` by at most `step` [rad]."""
    delta = (goal * current.inv()).as_rotvec()
    n = float(np.linalg.norm(delta))
    return goal if n <= step else Rotation.from_rotvec(delta * (step / n)) * current


def slew(current: np.ndarray, goal: np.ndarray, step: float) -> np.ndarray:
    d = goal - current
    n = float(np.linalg.norm(d))
    return goal.copy() if n <= step else current + d * (step / n)


class Approach(Phase):
    """Drive to the operator's stop (`op.to_stop`) and face `op.facing` [rad] with the arm at
    its ready pose; then reach."""

    name = "approach"

    def step(self, r: Reading) -> tuple[Command, str | None]:
        op = self.op
        ahead, vx, wz = op.to_stop(r)
        done = op.arrived(r, ahead, op.facing)
        return op.command(vx, wz, op.ready_target, op.ready_rotvec, 1.0), "reach" if done else None


class PhaseOperator:
    """The phase machine for one world: `__call__(reading) -> Command`, starting in the first
    of `phases` and moving to the phase each step names."""

    def __init__(self, phases: tuple[type[Phase], ...], world: BatchedWorld, cfg: ApproachConfig):
        """`world` gives the nominal commands (the ready pose), the arm mount and the control
        period; the operator keeps copies and reads nothing else from it."""
        self.cfg, self.dt = cfg, world.control_dt
        self.mount = np.asarray(world.spec.params.arm_mount_xyz, float)
        nominal_commands = world.nominal_commands()
        self.ready_target = np.asarray(nominal_commands[CMD_GRIPPER_POS], float)
        self.ready_rotvec = np.asarray(nominal_commands[CMD_GRIPPER_ROTVEC], float)
        self.first = phases[0].name
        self.phases = {p.name: p(self) for p in phases}
        self.phase: Phase | None = None

    @property
    def phase_name(self) -> str:
        return self.phase.name if self.phase else ""

    def command(self, vx, wz, target, rotvec, gripper) -> Command:
        v = np.zeros(CMD_DIM)
        v[CMD_VX], v[CMD_WZ] = vx, wz
        v[CMD_GRIPPER_POS], v[CMD_GRIPPER_ROTVEC] = target, rotvec
        return Command(v, float(gripper))

    def to_arm(self, p_world: np.ndarray, r: Reading) -> np.ndarray:
        return world_to_arm_frame(p_world[None], r.base_pos[None], np.array([r.base_yaw]),
                                  self.mount)[0]

    def rotvec(self, R_gripper: np.ndarray, r: Reading) -> np.ndarray:
        """A gripper orientation (world) as the command's yaw-frame rotation vector."""
        R_yaw = yaw_matrix(np.array([r.base_yaw]))[0]
        return Rotation.from_matrix(R_yaw.T @ R_gripper).as_rotvec()

    def drive_to(self, r: Reading, point: np.ndarray, facing: float,
                 shift: np.ndarray | None = None) -> tuple[float, float, float]:
        """(distance [m] still to go along the heading `facing` [rad], vx, wz) towards the spot
        that puts world `point` at the standoff ahead of the arm (moved by `shift` [2] [m]):
        heading for it while far, facing `facing` near it. Held after arrival too: the WBC's
        speed loop integrates its reference, so a robot that lagged on the way in would
        otherwise creep on towards the object."""
        c = self.cfg
        normal = rot2(facing) @ np.array([1.0, 0.0])
        shift = np.zeros(2) if shift is None else shift
        e = np.asarray(point)[:2] - normal * (c.standoff + self.mount[0]) + shift - r.base_pos[:2]
        ahead = float(e @ normal)
        lateral = float(normal[0] * e[1] - normal[1] * e[0])  # left of the normal
        heading = facing + (float(np.clip(c.lateral_gain * lateral, -0.3, 0.3))
                            if ahead > 0.15 else 0.0)
        vx = float(np.clip(c.approach_gain * ahead, -c.approach_speed, c.approach_speed))
        wz = float(np.clip(c.heading_gain * wrap(heading - r.base_yaw), -c.yaw_rate_max,
                           c.yaw_rate_max))
        return ahead, vx, wz

    def arrived(self, r: Reading, ahead: float, facing: float) -> bool:
        c = self.cfg
        return (abs(ahead) < c.arrive_tolerance and abs(r.forward_speed) < c.arrive_speed
                and abs(wrap(facing - r.base_yaw)) < c.arrive_heading)

    def __call__(self, r: Reading) -> Command:
        if self.phase is None:
            self.phase = self.phases[self.first]
            self.phase.begin(r)
        cmd, nxt = self.phase.step(r)
        if nxt is not None:
            self.phase = self.phases[nxt]
            self.phase.begin(r)
        return cmd


def pitched_grasp(yaw: float, pitch: float) -> np.ndarray:
    """[3, 3] the grasp frame (world) approaching along heading `yaw` [rad], pitched `pitch`
    [rad] down, the fingers closing horizontally (y to the left of the approach): x = (-sin p,
    0, -cos p), z = (cos p, 0, -sin p) before the turn by yaw."""
    c, s = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    R_yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return R_yaw @ np.array([[-s, 0.0, c], [0.0, 1.0, 0.0], [-c, 0.0, -s]])
