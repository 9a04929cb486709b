"""The door tasks (pull and push): a phase state machine that plays the operator, and criteria.

The operator issues what teleop issues (sim.layout's command vector: vx [m/s], wz [rad/s], the
gripper target in the arm frame [m] and its rotation vector in the yaw frame [rad], plus the
gripper opening in [0, 1]), so WBC, policy or hybrid execute it alike. It knows the door as a
person in front of it does: its config (where it stands, its size) and the angles of its hinge
and handle (read through `BatchedWorld.object_qpos`); the robot's own pose comes from the
world's signals.

Phases, in order (one small class each, `PHASES`, then `PUSH_PHASES` after the turn of a push
door):
    approach  drive in front of the handle, facing the door, arm in its ready pose, fingers open
    reach     bring the open gripper in front of the lever, then around it
    grasp     close the fingers and wait for them to settle on the lever
    turn      turn the lever down past the latch's clear angle along its arc
    pull      (pull) hold the lever turned and draw it along the door's arc while backing up
    push      (push) hold the lever turned and push it along the door's arc while driving on
    release   (push) open the fingers and back the hand off the lever
    pass      (push) drive through the doorway, the hand ahead pushing the panel further open

Success (`DoorCriteria`): the hinge opens to at least 0.5 rad within 20 s; for push the robot's
base (its origin) must also be past the frame line (the wall's far face). Failures, first come:
fell (sim.falls), constraint tripped (an arm link, fingers excepted, pressed on with more than
40 N: the arm rammed the door or the wall), dropped (the grasp point left the lever by more than
4 cm while the operator meant to hold it), timed out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..config import ResetConfig, SimConfig
from ..falls import FallCriteria
from ..layout import CMD_DIM, CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ
from ..observation import world_to_arm_frame, yaw_matrix
from ..protocol import Controller
from ..scenes.door import (HANDLE_JOINT, HANDLE_POS_SENSOR, HINGE_JOINT, DoorConfig, lever_pose,
                           rot_z)
from ..world import BatchedWorld


def _grasp_frames(pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """The gripper's frame in the lever's (columns x, y, z of the grasp frame): the approach (z)
    into the door, pitched `pitch` [rad] down, and the fingers closing across the lever (y up,
    leaning with the approach), so that the upper finger pushes the lever down; and the frame
    on the way there, fingers still closing along the lever as in the ready pose."""
    c, s = math.cos(pitch), math.sin(pitch)
    approach = np.array([c, 0.0, -s])
    grasp = np.column_stack([[0.0, 1.0, 0.0], [s, 0.0, c], approach])
    along = np.column_stack([[-s, 0.0, -c], [0.0, 1.0, 0.0], approach])
    return grasp, along


# Pitched down 0.5 rad: with the approach level the wrist straightens (j5 near 0), where the
# forearm roll (j4) and the wrist roll (j6) line up and a local IK winds them against each other
# onto their limits. The reach pitches first (j5), then rolls the fingers a quarter turn (j6).
GRASP_IN_LEVER, GRASP_PITCHED = _grasp_frames(0.5)

OUTCOMES = ("success", "fell", "constraint_tripped", "dropped", "timed_out")
HOLDING = ("turn", "pull", "push")  # the phases in which the fingers must keep the lever


@dataclass(frozen=True)
class DoorCriteria:
    open_angle: float = 0.5  # [rad] success: the hinge opened this far
    time_limit: float = 20.0  # [s]
    drop_distance: float = 0.04  # [m] grasp point to lever after the grasp: dropped
    max_arm_contact_force: float = 40.0  # [N] on any arm link (fingers excepted)
    falls: FallCriteria = field(default_factory=FallCriteria)


@dataclass(frozen=True)
class DoorTaskConfig:
    """The operator's gains and thresholds."""

    # [m] arm-frame x of the grasp point when the robot stops: the wrist sits 0.15 m behind it,
    # and much closer in the elbow folds onto its limit
    standoff: float = 0.38
    approach_speed: float = 0.3  # [m/s] at most
    approach_gain: float = 1.2  # [1/s] vx per metre to go
    heading_gain: float = 1.5  # [1/s] wz per radian of heading error
    lateral_gain: float = 3.0  # [rad/m] heading offset per metre of lateral error, while far
    yaw_rate_max: float = 0.4  # [rad/s]
    arrive_tolerance: float = 0.03  # [m] along the door normal
    arrive_speed: float = 0.05  # [m/s] settled
    pregrasp_distance: float = 0.10  # [m] in front of the lever along the approach axis
    grasp_depth: float = 0.0  # [m] past the lever's axis along the approach axis
    target_speed: float = 0.25  # [m/s] slew of the gripper target
    reach_tolerance: float = 0.015  # [m] gripper to target before the next step
    reach_turn_tolerance: float = 0.15  # [rad] gripper to target orientation, likewise
    turn_speed: float = 1.0  # [rad/s] slew of the gripper target's orientation
    reach_timeout: float = 3.0  # [s] each reach step moves on after this even if not there
    grasp_time: float = 0.6  # [s] fingers closing
    turn_angle: float = 0.65  # [rad] the lever is turned this far (latch clears near 0.29)
    turn_rate: float = 0.6  # [rad/s]
    turn_margin: float = 0.05  # [rad] past the clear angle before pulling
    turn_timeout: float = 3.0  # [s]
    pull_lead: float = 0.12  # [rad] of door angle the target runs ahead of the door
    pull_rate: float = 0.2  # [rad/s] most the commanded door angle advances
    backup_gain: float = 1.5  # [1/s] vx per metre the grasp point is closer than standoff
    backup_speed: float = 0.25  # [m/s] at most
    release_angle: float = 0.35  # [rad] (push) the lever is let go once the door is this open
    release_time: float = 0.6  # [s] fingers opening, hand backing off
    release_distance: float = 0.08  # [m] the hand backs off the lever along the approach
    pass_clearance: float = 0.08  # [m] (push) the robot's side to the free edge's wall
    pass_speed: float = 0.2  # [m/s]
    pass_hand: tuple[float, float, float] = (0.36, 0.10, 0.05)  # [m] arm frame, pushing ahead


@dataclass
class Reading:
    """What the operator sees at one step (one world)."""

    t: float  # [s] since the episode start
    base_pos: np.ndarray  # [3] world
    base_yaw: float  # [rad]
    forward_speed: float  # [m/s] yaw frame x
    gripper_pos_arm: np.ndarray  # [3] arm frame
    gripper_rot: np.ndarray  # [3, 3] grasp frame to world
    hinge: float  # [rad]
    handle: float  # [rad]


@dataclass
class Command:
    vector: np.ndarray  # [CMD_DIM]
    gripper: float  # opening in [0, 1]


class Phase:
    """One phase: `step` returns the command and the name of the next phase (None: stay)."""

    name = ""

    def __init__(self, op: "DoorOperator"):
        self.op, self.start = op, None

    def begin(self, r: Reading) -> None:
        self.start = r.t

    def elapsed(self, r: Reading) -> float:
        return r.t - self.start

    def step(self, r: Reading) -> tuple[Command, str | None]:
        raise NotImplementedError


class Approach(Phase):
    name = "approach"

    def step(self, r):
        op, c = self.op, self.op.cfg
        ahead, vx, wz = op.to_stop(r)
        done = (abs(ahead) < c.arrive_tolerance and abs(r.forward_speed) < c.arrive_speed
                and abs(wrap(op.door.yaw - r.base_yaw)) < 0.05)
        return op.command(vx, wz, op.ready_target, op.ready_rotvec, 1.0), "reach" if done else None


class Reach(Phase):
    """Three waypoints, so that the fingers never sweep through the lever: back and aside to
    the pre-grasp point at the ready pose's height while the wrist pitches the approach axis
    level, up to the pre-grasp point while it rolls the fingers vertical, then in along the
    approach axis around the lever. Orientations are slewed at a bounded rate."""

    name = "reach"

    def begin(self, r):
        super().begin(r)
        self.stage, self.stage_start = 0, r.t
        self.start_z = float(r.gripper_pos_arm[2])
        self.target = r.gripper_pos_arm.copy()
        self.rotation = Rotation.from_matrix(r.gripper_rot)  # commanded, world frame

    def step(self, r):
        op, c = self.op, self.op.cfg
        p, R = lever_pose(op.door, r.hinge, r.handle)
        R_goal = R @ (GRASP_PITCHED if self.stage == 0 else GRASP_IN_LEVER)
        depth = -c.pregrasp_distance if self.stage < 2 else c.grasp_depth
        goal = op.to_arm(p + depth * R_goal[:, 2], r)
        if self.stage == 0:
            goal[2] = self.start_z
        self.target = slew(self.target, goal, c.target_speed * op.dt)
        self.rotation = turn_towards(self.rotation, Rotation.from_matrix(R_goal),
                                     c.turn_speed * op.dt)
        err = float(np.linalg.norm(r.gripper_pos_arm - goal))
        turn = Rotation.from_matrix(R_goal.T @ r.gripper_rot).magnitude()
        _, vx, wz = op.to_stop(r)
        cmd = op.command(vx, wz, self.target, op.rotvec(self.rotation.as_matrix(), r), 1.0)
        # the last step needs only the position: the orientation was settled before, and the
        # lever's contact can hold it a little off
        there = err < c.reach_tolerance and (turn < c.reach_turn_tolerance or self.stage == 2)
        if there or r.t - self.stage_start > c.reach_timeout:
            if self.stage == 2:
                return cmd, "grasp"
            self.stage, self.stage_start = self.stage + 1, r.t
        return cmd, None


class Grasp(Phase):
    name = "grasp"

    def step(self, r):
        op = self.op
        p, R = lever_pose(op.door, r.hinge, r.handle)
        _, vx, wz = op.to_stop(r)
        cmd = op.command(vx, wz, op.to_arm(p, r), op.rotvec(R @ GRASP_IN_LEVER, r), 0.0)
        return cmd, "turn" if self.elapsed(r) > op.cfg.grasp_time else None


class Turn(Phase):
    name = "turn"

    def begin(self, r):
        super().begin(r)
        self.angle = r.handle

    def step(self, r):
        op, c = self.op, self.op.cfg
        self.angle = min(c.turn_angle, self.angle + c.turn_rate * op.dt)
        p, R = lever_pose(op.door, r.hinge, self.angle)
        _, vx, wz = op.to_stop(r)
        cmd = op.command(vx, wz, op.to_arm(p, r), op.rotvec(R @ GRASP_IN_LEVER, r), 0.0)
        free = r.handle > op.door.latch_clear_angle + c.turn_margin
        return cmd, op.after_turn if free or self.elapsed(r) > c.turn_timeout else None


class Pull(Phase):
    name = "pull"

    def begin(self, r):
        super().begin(r)
        self.door_cmd = r.hinge
        self.lever = lever_pose(self.op.door, r.hinge, self.op.cfg.turn_angle)[0]

    def step(self, r):
        op, c = self.op, self.op.cfg
        self.door_cmd = min(self.door_cmd + c.pull_rate * op.dt, r.hinge + c.pull_lead)
        p, R = lever_pose(op.door, self.door_cmd, c.turn_angle)
        target = op.to_arm(p, r)
        # back up as fast as the lever comes (its commanded velocity along the heading), and
        # close what is left of the gap to the standoff
        heading = np.array([math.cos(r.base_yaw), math.sin(r.base_yaw), 0.0])
        feed = float((p - self.lever) @ heading) / op.dt
        self.lever = p
        vx = float(np.clip(feed + c.backup_gain * (r.gripper_pos_arm[0] - c.standoff),
                           -c.backup_speed, c.backup_speed))
        # turn towards the lever as it swings aside, so that it stays in front of the arm
        bearing = math.atan2(r.gripper_pos_arm[1], max(r.gripper_pos_arm[0], 0.05))
        wz = float(np.clip(c.heading_gain * bearing, -c.yaw_rate_max, c.yaw_rate_max))
        return op.command(vx, wz, target, op.rotvec(R @ GRASP_IN_LEVER, r), 0.0), None


class Push(Phase):
    name = "push"

    def begin(self, r):
        super().begin(r)
        self.door_cmd = r.hinge
        self.lever = lever_pose(self.op.door, r.hinge, self.op.cfg.turn_angle)[0]

    def step(self, r):
        op, c = self.op, self.op.cfg
        self.door_cmd = min(self.door_cmd + c.pull_rate * op.dt, r.hinge + c.pull_lead)
        p, R = lever_pose(op.door, self.door_cmd, c.turn_angle)
        heading = np.array([math.cos(r.base_yaw), math.sin(r.base_yaw), 0.0])
        feed = float((p - self.lever) @ heading) / op.dt  # follow the lever as it swings away
        self.lever = p
        vx = float(np.clip(feed + c.backup_gain * (r.gripper_pos_arm[0] - c.standoff),
                           -c.backup_speed, c.backup_speed))
        cmd = op.command(vx, op.along_passage(r), op.to_arm(p, r),
                         op.rotvec(R @ GRASP_IN_LEVER, r), 0.0)
        return cmd, "release" if r.hinge >= c.release_angle else None


class Release(Phase):
    name = "release"

    def step(self, r):
        op, c = self.op, self.op.cfg
        p, R = lever_pose(op.door, r.hinge, r.handle)
        R_grasp = R @ GRASP_IN_LEVER
        back = op.to_arm(p - c.release_distance * R_grasp[:, 2], r)
        cmd = op.command(0.0, op.along_passage(r), back, op.rotvec(R_grasp, r), 1.0)
        return cmd, "pass" if self.elapsed(r) > c.release_time else None


class Pass(Phase):
    name = "pass"

    def begin(self, r):
        super().begin(r)
        self.target = r.gripper_pos_arm.copy()
        self.rotation = Rotation.from_matrix(r.gripper_rot)

    def step(self, r):
        op, c = self.op, self.op.cfg
        self.target = slew(self.target, np.array(c.pass_hand), c.target_speed * op.dt)
        # the hand level ahead, as on the lever: the fingertips meet the panel first
        _, R = lever_pose(op.door, 0.0, 0.0)
        R_hand = rot_z(r.base_yaw - op.door.yaw) @ R @ GRASP_IN_LEVER
        self.rotation = turn_towards(self.rotation, Rotation.from_matrix(R_hand),
                                     c.turn_speed * op.dt)
        return op.command(c.pass_speed, op.along_passage(r), self.target,
                          op.rotvec(self.rotation.as_matrix(), r), 0.0), None


PHASES: tuple[type[Phase], ...] = (Approach, Reach, Grasp, Turn, Pull)
PUSH_PHASES: tuple[type[Phase], ...] = (Push, Release, Pass)  # after Turn, for a push door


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


class DoorOperator:
    """The phase machine for one world: `__call__(reading) -> Command`."""

    def __init__(self, door: DoorConfig, nominal_commands: np.ndarray, mount: np.ndarray,
                 dt: float, cfg: DoorTaskConfig | None = None, half_width: float = 0.19):
        """half_width [m]: the robot's, wheels included (the push drives it through)."""
        self.door, self.cfg, self.dt = door, cfg or DoorTaskConfig(), dt
        self.mount = np.asarray(mount, float)
        self.ready_target = np.asarray(nominal_commands[CMD_GRIPPER_POS], float)
        self.ready_rotvec = np.asarray(nominal_commands[CMD_GRIPPER_ROTVEC], float)
        # push: stand in line with the doorway's passage (its free-edge side, clear of the
        # wall by pass_clearance), not with the lever
        self.passage_y = door.doorway[0] + half_width + self.cfg.pass_clearance  # door frame
        lever_y = -door.width + door.handle_edge_offset + door.grasp_offset
        side = rot2(door.yaw) @ np.array([0.0, 1.0])
        self.stop_shift = side * (self.passage_y - lever_y) if door.push else np.zeros(2)
        self.after_turn = "push" if door.push else "pull"
        self.phases = {p.name: p(self) for p in (*PHASES, *PUSH_PHASES)}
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

    def door_frame(self, p_world: np.ndarray) -> np.ndarray:
        """A world point [2 or 3] in the door frame (xy) [m]."""
        return rot2(self.door.yaw).T @ (np.asarray(p_world)[:2] - self.door.door_origin()[:2])

    def along_passage(self, r: Reading) -> float:
        """wz [rad/s] that faces the doorway and steers onto its passage line."""
        c = self.cfg
        lateral = self.passage_y - float(self.door_frame(r.base_pos)[1])  # left of the robot
        heading = self.door.yaw + float(np.clip(c.lateral_gain * lateral, -0.3, 0.3))
        return float(np.clip(c.heading_gain * wrap(heading - r.base_yaw), -c.yaw_rate_max,
                             c.yaw_rate_max))

    def to_stop(self, r: Reading) -> tuple[float, float, float]:
        """(distance [m] still to go along the door's normal, vx, wz) towards the spot in front
        of the lever: heading for it while far, facing the door near it. Held after arrival
        too: the WBC's speed loop integrates its reference, so a robot that lagged on the way
        in would otherwise creep on towards the door."""
        c = self.cfg
        p, _ = lever_pose(self.door, 0.0, 0.0)
        normal = rot2(self.door.yaw) @ np.array([1.0, 0.0])  # into the door
        e = (p[:2] - normal * (c.standoff + self.mount[0]) + self.stop_shift
             - r.base_pos[:2])
        ahead = float(e @ normal)
        lateral = float(normal[0] * e[1] - normal[1] * e[0])  # left of the normal
        heading = self.door.yaw + (float(np.clip(c.lateral_gain * lateral, -0.3, 0.3))
                                   if ahead > 0.15 else 0.0)
        vx = float(np.clip(c.approach_gain * ahead, -c.approach_speed, c.approach_speed))
        wz = float(np.clip(c.heading_gain * wrap(heading - r.base_yaw), -c.yaw_rate_max,
                           c.yaw_rate_max))
        return ahead, vx, wz

    def __call__(self, r: Reading) -> Command:
        if self.phase is None:
            self.phase = self.phases[PHASES[0].name]
            self.phase.begin(r)
        cmd, nxt = self.phase.step(r)
        if nxt is not None:
            self.phase = self.phases[nxt]
            self.phase.begin(r)
        return cmd


def read(world: BatchedWorld, t: float, i: int = 0) -> Reading:
    """The operator's reading of world i."""
    sig = world.signals()
    return Reading(t=t, base_pos=sig.base_pos_world[i].copy(), base_yaw=float(sig.base_yaw[i]),
                   forward_speed=float(sig.base_vel_yaw[i, 0]),
                   gripper_pos_arm=sig.gripper_pos_arm[i].copy(),
                   gripper_rot=sig.gripper_rot_world[i].copy(),
                   hinge=float(world.object_qpos(HINGE_JOINT)[i]),
                   handle=float(world.object_qpos(HANDLE_JOINT)[i]))


def past_frame_line(door: DoorConfig, base_pos: np.ndarray) -> bool:
    """The base origin is beyond the wall's far face (push: through the doorway)."""
    c, s = math.cos(door.yaw), math.sin(door.yaw)
    d = np.asarray(base_pos)[:2] - door.door_origin()[:2]
    return float(c * d[0] + s * d[1]) >= door.thickness


def outcome(world: BatchedWorld, criteria: DoorCriteria, t: float, holding: bool,
            door: DoorConfig, i: int = 0) -> str | None:
    """The episode's end at this step, or None while it goes on."""
    sig = world.signals()
    if world.object_qpos(HINGE_JOINT)[i] >= criteria.open_angle and (
            not door.push or past_frame_line(door, sig.base_pos_world[i])):
        return "success"
    if criteria.falls.fallen(sig)[i]:
        return "fell"
    if np.linalg.norm(sig.arm_contact_force[i], axis=-1).max() > criteria.max_arm_contact_force:
        return "constraint_tripped"
    if holding:
        lever = world.scene_sensor(HANDLE_POS_SENSOR)[i]
        if np.linalg.norm(sig.gripper_pos_world[i] - lever) > criteria.drop_distance:
            return "dropped"
    if t >= criteria.time_limit:
        return "timed_out"
    return None


@dataclass
class EpisodeResult:
    outcome: str  # one of OUTCOMES
    time: float  # [s] sim time at the end
    max_hinge: float  # [rad] widest the door opened
    phases: dict[str, float]  # phase name -> sim time [s] it began


def run_episode(controller: Controller, door: DoorConfig, seed: int = 0,
                cfg: DoorTaskConfig | None = None, criteria: DoorCriteria | None = None,
                on_step=None) -> EpisodeResult:
    """One door episode in a fresh one-world scene; `on_step(world, operator)` after each step
    (a recorder). The robot starts at the origin facing +x (yaw within +-0.05 rad)."""
    from ..mujoco_world import MujocoWorld
    from ..scenes.door import door_model

    criteria = criteria or DoorCriteria()
    sim = SimConfig(n_envs=1, n_threads=1, seed=seed, reset=ResetConfig(yaw_range=0.05))
    with MujocoWorld(sim, model=door_model(door)) as world:
        world.reset()
        p = world.spec.params
        op = DoorOperator(door, world.nominal_commands(), p.arm_mount_xyz, world.control_dt, cfg,
                          half_width=p.hip_xyz[1] + p.wheel_offset_y + 0.5 * p.wheel_width)
        controller.reset(np.arange(1), world.state())
        phases: dict[str, float] = {}
        t, max_hinge, end = 0.0, 0.0, None
        while end is None:
            r = read(world, t)
            cmd = op(r)
            phases.setdefault(op.phase_name, t)
            world.set_commands(cmd.vector[None])
            world.set_gripper(np.array([cmd.gripper]))
            action = controller.act(world.observe(), world.state(), cmd.vector[None])
            world.step(action)
            t += world.control_dt
            max_hinge = max(max_hinge, float(world.object_qpos(HINGE_JOINT)[0]))
            if on_step is not None:
                on_step(world, op)
            end = outcome(world, criteria, t, op.phase_name in HOLDING, door)
        return EpisodeResult(end, t, max_hinge, phases)
