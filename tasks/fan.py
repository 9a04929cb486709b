"""The fan task: a phase state machine that plays the operator, and the task's criteria.

The operator issues teleop's command vector (tasks.operator), so WBC, policy or hybrid
execute it alike. It knows the fan as a person in front of it does: its config (where it
stands, the console's slope, the detent pitch) and the knob's angle (read through
`BatchedWorld.object_qpos`); the robot's own pose comes from the world's signals.

Phases, in order (one small class each, `PHASES`):
    approach  drive in front of the knob, facing the fan, arm in its ready pose, fingers open
    reach     bring the open gripper onto the knob's axis in front of the fin, the fingers
              either side of it, then in along the axis
    grasp     close the fingers across the fin and wait for them to settle
    twist     turn the gripper about the knob's axis, clockwise, past the next detent

Success (`FanCriteria`): within 10 s the knob sits in the next detent's seat: past the tooth's
crest and within `seat_tolerance` of the detent's angle, where the detent's spring pulls it in if
let go. Failures as every task's (tasks.episode): fell, constraint tripped, dropped (the
grasp point 4 cm off the fin while twisting), timed out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wlm.sim.disturbances import NOMINAL, Disturbance
from wlm.sim.protocol import Controller
from wlm.sim.scenes.fan import KNOB_JOINT, KNOB_POS_SENSOR, FanConfig, knob_pose
from wlm.sim.world import BatchedWorld
from . import episode
from .episode import EpisodeResult, TaskCriteria
from .operator import (Approach, ApproachConfig, Phase, PhaseOperator, Reading, WaypointReach,
                       robot_reading)

# the knob turns on its joint; the fingers keep its fin while twisting
KNOB = episode.HeldPart(KNOB_JOINT, KNOB_POS_SENSOR, ("twist",))


@dataclass(frozen=True)
class FanCriteria(TaskCriteria):
    time_limit: float = 10.0  # [s]
    seat_tolerance: float = 0.1  # [rad] short of the next detent that still counts as in it

    def success_angle(self, fan: FanConfig) -> float:
        """[rad] the knob angle from which it counts as turned past its next detent."""
        return fan.detent_pitch - self.seat_tolerance


@dataclass(frozen=True)
class FanTaskConfig(ApproachConfig):
    """The operator's gains and thresholds (the approach's in ApproachConfig)."""

    pregrasp_distance: float = 0.08  # [m] in front of the fin along the knob's axis
    twist_overshoot: float = 0.12  # [rad] the twist aims this far past the next detent
    twist_rate: float = 1.0  # [rad/s] of the commanded knob angle


@dataclass
class FanReading(Reading):
    knob: float  # [rad]


class Reach(WaypointReach):
    """To the pre-grasp point on the knob's axis at the ready pose's height while the wrist
    turns the gripper into the knob's frame (fingers closing across the fin), to the pre-grasp
    point, then in along the axis onto the fin."""

    def grasp(self, r):
        return knob_pose(self.op.fan, r.knob)


class Grasp(Phase):
    name = "grasp"

    def step(self, r):
        op = self.op
        p, R = knob_pose(op.fan, r.knob)
        _, vx, wz = op.to_stop(r)
        cmd = op.command(vx, wz, op.to_arm(p, r), op.rotvec(R, r), 0.0)
        return cmd, "twist" if self.elapsed(r) > op.cfg.grasp_time else None


class Twist(Phase):
    """The commanded knob angle slews to the next detent and a little past it; the gripper's
    target turns with it about the knob's axis (the grasp point stays on the axis)."""

    name = "twist"

    def begin(self, r):
        super().begin(r)
        self.angle = r.knob
        self.goal = self.op.fan.detent_pitch * (np.floor(r.knob / self.op.fan.detent_pitch + 0.5)
                                                + 1) + self.op.cfg.twist_overshoot

    def step(self, r):
        op, c = self.op, self.op.cfg
        self.angle = min(self.goal, self.angle + c.twist_rate * op.dt)
        p, R = knob_pose(op.fan, self.angle)
        _, vx, wz = op.to_stop(r)
        return op.command(vx, wz, op.to_arm(p, r), op.rotvec(R, r), 0.0), None


PHASES: tuple[type[Phase], ...] = (Approach, Reach, Grasp, Twist)


class FanOperator(PhaseOperator):
    """The fan's phase machine for one world: `__call__(reading) -> Command`."""

    def __init__(self, fan: FanConfig, world: BatchedWorld, cfg: FanTaskConfig | None = None):
        super().__init__(PHASES, world, cfg or FanTaskConfig())
        self.fan = fan
        self.facing = fan.yaw  # [rad] the heading of the stop (operator.Approach)

    def to_stop(self, r: Reading) -> tuple[float, float, float]:
        """(distance [m] still to go, vx, wz) towards the spot in front of the knob."""
        return self.drive_to(r, knob_pose(self.fan, 0.0)[0], self.fan.yaw)


def read(world: BatchedWorld, t: float, i: int = 0) -> FanReading:
    """The operator's reading of world i."""
    return FanReading(**robot_reading(world, t, i), knob=float(world.object_qpos(KNOB_JOINT)[i]))


def run_episode(controller: Controller, fan: FanConfig, seed: int = 0,
                cfg: FanTaskConfig | None = None, criteria: FanCriteria | None = None,
                on_step=None, disturbance: Disturbance = NOMINAL,
                on_reset=None) -> EpisodeResult:
    """One fan episode in a fresh one-world scene (tasks.episode.run_part_episode); its
    peak is the farthest the knob turned [rad], its success the knob at
    `criteria.success_angle`."""
    from wlm.sim.scenes.fan import fan_model

    criteria = criteria or FanCriteria()
    success_angle = criteria.success_angle(fan)
    return episode.run_part_episode(
        controller, fan_model(fan), lambda world: FanOperator(fan, world, cfg), read, KNOB,
        criteria, lambda world: world.object_qpos(KNOB_JOINT)[0] >= success_angle, seed, on_step,
        disturbance, on_reset)
