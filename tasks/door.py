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
from dataclasses import dataclass

import numpy as np

from wlm.sim.disturbances import NOMINAL, Disturbance
from wlm.sim.protocol import Controller
from wlm.sim.scenes.compose import rot_z
from wlm.sim.scenes.door import HANDLE_JOINT, HANDLE_POS_SENSOR, HINGE_JOINT, DoorConfig, lever_pose
from wlm.sim.world import BatchedWorld
from . import episode
from .episode import EpisodeResult, TaskCriteria
from .operator import (Approach, ApproachConfig, HandPhase, Phase, PhaseOperator, Reading,
                       WaypointReach, robot_reading, rot2, wrap)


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

# the lever: the door opens on its hinge; the fingers keep the lever while turning and moving it
LEVER = episode.HeldPart(HINGE_JOINT, HANDLE_POS_SENSOR, ("turn", "pull", "push"))


@dataclass(frozen=True)
class DoorCriteria(TaskCriteria):
    open_angle: float = 0.5  # [rad] success: the hinge opened this far (within time_limit)


@dataclass(frozen=True)
class DoorTaskConfig(ApproachConfig):
    """The operator's gains and thresholds (the approach's in ApproachConfig)."""

    pregrasp_distance: float = 0.10  # [m] in front of the lever along the approach axis
    grasp_depth: float = 0.0  # [m] past the lever's axis along the approach axis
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
class DoorReading(Reading):
    hinge: float  # [rad]
    handle: float  # [rad]


class Reach(WaypointReach):
    """Round the lever: back and aside to the pre-grasp point at the ready pose's height while
    the wrist pitches the approach axis level, up to the pre-grasp point while it rolls the
    fingers vertical, then in along the approach axis around the lever."""

    @property
    def final_depth(self) -> float:
        return self.op.cfg.grasp_depth

    def grasp(self, r):
        p, R = lever_pose(self.op.door, r.hinge, r.handle)
        return p, R @ (GRASP_PITCHED if self.stage == 0 else GRASP_IN_LEVER)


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


class FollowLever(Phase):
    """Pull and push: the hand holds the turned lever and draws it along the door's arc at the
    config's rate, and the base follows the lever along its heading."""

    def begin(self, r):
        super().begin(r)
        self.door_cmd = r.hinge
        self.lever = lever_pose(self.op.door, r.hinge, self.op.cfg.turn_angle)[0]

    def follow(self, r) -> tuple[np.ndarray, np.ndarray, float]:
        """(lever point [m] world, lever frame, vx [m/s]) of this step: the base moves as fast as
        the lever comes or goes along its heading, and closes what is left of the gap to the
        standoff."""
        op, c = self.op, self.op.cfg
        self.door_cmd = min(self.door_cmd + c.pull_rate * op.dt, r.hinge + c.pull_lead)
        p, R = lever_pose(op.door, self.door_cmd, c.turn_angle)
        heading = np.array([math.cos(r.base_yaw), math.sin(r.base_yaw), 0.0])
        feed = float((p - self.lever) @ heading) / op.dt
        self.lever = p
        vx = float(np.clip(feed + c.backup_gain * (r.gripper_pos_arm[0] - c.standoff),
                           -c.backup_speed, c.backup_speed))
        return p, R, vx


class Pull(FollowLever):
    name = "pull"

    def step(self, r):
        op, c = self.op, self.op.cfg
        p, R, vx = self.follow(r)
        # turn towards the lever as it swings aside, so that it stays in front of the arm
        bearing = math.atan2(r.gripper_pos_arm[1], max(r.gripper_pos_arm[0], 0.05))
        wz = float(np.clip(c.heading_gain * bearing, -c.yaw_rate_max, c.yaw_rate_max))
        return op.command(vx, wz, op.to_arm(p, r), op.rotvec(R @ GRASP_IN_LEVER, r), 0.0), None


class Push(FollowLever):
    name = "push"

    def step(self, r):
        op, c = self.op, self.op.cfg
        p, R, vx = self.follow(r)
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


class Pass(HandPhase):
    name = "pass"

    def step(self, r):
        op, c = self.op, self.op.cfg
        # the hand level ahead, as on the lever: the fingertips meet the panel first
        _, R = lever_pose(op.door, 0.0, 0.0)
        self.slew_hand(np.array(c.pass_hand), rot_z(r.base_yaw - op.door.yaw) @ R @ GRASP_IN_LEVER)
        return op.command(c.pass_speed, op.along_passage(r), self.target,
                          op.rotvec(self.rotation.as_matrix(), r), 0.0), None


PHASES: tuple[type[Phase], ...] = (Approach, Reach, Grasp, Turn, Pull)
PUSH_PHASES: tuple[type[Phase], ...] = (Push, Release, Pass)  # after Turn, for a push door


class DoorOperator(PhaseOperator):
    """The door's phase machine for one world: `__call__(reading) -> Command`."""

    def __init__(self, door: DoorConfig, world: BatchedWorld, cfg: DoorTaskConfig | None = None):
        super().__init__((*PHASES, *PUSH_PHASES), world, cfg or DoorTaskConfig())
        half_width = episode.half_width(world)  # [m] wheels included: the push drives it through
        self.door = door
        self.facing = door.yaw  # [rad] the heading of the stop (operator.Approach)
        # push: stand in line with the doorway's passage (its free-edge side, clear of the
        # wall by pass_clearance), not with the lever
        self.passage_y = door.doorway[0] + half_width + self.cfg.pass_clearance  # door frame
        lever_y = -door.width + door.handle_edge_offset + door.grasp_offset
        side = rot2(door.yaw) @ np.array([0.0, 1.0])
        self.stop_shift = side * (self.passage_y - lever_y) if door.push else np.zeros(2)
        self.after_turn = "push" if door.push else "pull"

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
        of the lever (push: in line with the passage)."""
        p, _ = lever_pose(self.door, 0.0, 0.0)
        return self.drive_to(r, p, self.door.yaw, self.stop_shift)


def read(world: BatchedWorld, t: float, i: int = 0) -> DoorReading:
    """The operator's reading of world i."""
    return DoorReading(**robot_reading(world, t, i),
                   hinge=float(world.object_qpos(HINGE_JOINT)[i]),
                   handle=float(world.object_qpos(HANDLE_JOINT)[i]))


def past_frame_line(door: DoorConfig, base_pos: np.ndarray) -> bool:
    """The base origin is beyond the wall's far face (push: through the doorway)."""
    c, s = math.cos(door.yaw), math.sin(door.yaw)
    d = np.asarray(base_pos)[:2] - door.door_origin()[:2]
    return float(c * d[0] + s * d[1]) >= door.thickness


def run_episode(controller: Controller, door: DoorConfig, seed: int = 0,
                cfg: DoorTaskConfig | None = None, criteria: DoorCriteria | None = None,
                on_step=None, disturbance: Disturbance = NOMINAL,
                on_reset=None) -> EpisodeResult:
    """One door episode in a fresh one-world scene (tasks.episode.run_part_episode); its
    peak is the widest the door opened [rad]. Success: open to `criteria.open_angle` (a push
    door: and the robot through the doorway)."""
    from wlm.sim.scenes.door import door_model

    criteria = criteria or DoorCriteria()

    def opened(world: BatchedWorld) -> bool:
        return world.object_qpos(HINGE_JOINT)[0] >= criteria.open_angle and (
            not door.push or past_frame_line(door, world.signals().base_pos_world[0]))

    return episode.run_part_episode(controller, door_model(door),
                                    lambda world: DoorOperator(door, world, cfg), read, LEVER,
                                    criteria, opened, seed, on_step, disturbance,
                                    on_reset)
