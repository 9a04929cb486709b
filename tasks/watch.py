"""What `wlm task` measures of a task episode, step by step, for readers other than the task's
own episode runner: the teleop page's readout and the recorded sessions (learning.recording).

A watch reads the scene (joint angles, sensors) and judges the outcome by the task's own
criteria (its `TaskCriteria` subclass and the success tests of tasks.door, .fan, .baton);
the first outcome decided is kept until `reset`. Who "means to hold" the part (the drop test)
is either told (`holding=`, the scripted operator's holding phases) or, for a person, inferred:
holding starts when the fingers are commanded closed (opening < `closed_below`) with the grasp
point within the criteria's `drop_distance` of the part's grip point, and ends when they are
commanded open again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wlm.sim.scenes.baton import BatonConfig
from wlm.sim.scenes.door import HANDLE_JOINT, HANDLE_POS_SENSOR, HINGE_JOINT, DoorConfig
from wlm.sim.scenes.fan import KNOB_JOINT, KNOB_POS_SENSOR, FanConfig
from wlm.sim.world import BatchedWorld
from . import baton as baton_task
from . import door as door_task
from .episode import TaskCriteria, failure

UNDECIDED = "undecided"  # the episode ended before the criteria decided (a reset, a stop)


@dataclass(frozen=True)
class WatchConfig:
    closed_below: float = 0.5  # gripper opening command under which the fingers count as closed
    unlatched_hinge: float = 0.05  # [rad] the door this open with the lever past the clear angle


class TaskWatch:
    """The measures and the outcome of one task episode. `update(world, t, opening)` after each
    step returns the readout: `task`, `t` [s], `time_left_s`, the task's measures, `holding`,
    `outcome` (None while undecided) and `outcome_t` [s]."""

    def __init__(self, task: str, scene, criteria: TaskCriteria, cfg: WatchConfig | None = None):
        self.task, self.scene, self.criteria = task, scene, criteria
        self.cfg = cfg or WatchConfig()
        self.reset()

    def reset(self) -> None:
        self.outcome: str | None = None
        self.outcome_t: float | None = None
        self.holding = False

    # ---- per task (subclasses) ----------------------------------------------------------------
    def grip_point(self, world: BatchedWorld) -> np.ndarray:
        """[3] world [m]: where the grasp point must stay while the part is held."""
        raise NotImplementedError

    def measures(self, world: BatchedWorld, t: float) -> dict:
        raise NotImplementedError

    def judge(self, world: BatchedWorld, t: float) -> str | None:
        raise NotImplementedError

    # ---- shared -------------------------------------------------------------------------------
    def _infer_holding(self, world: BatchedWorld, opening: float) -> bool:
        if opening >= self.cfg.closed_below:
            return False
        if self.holding:
            return True
        gap = np.linalg.norm(world.signals().gripper_pos_world[0] - self.grip_point(world))
        return bool(gap <= self.criteria.drop_distance)

    def update(self, world: BatchedWorld, t: float, opening: float,
               holding: bool | None = None) -> dict:
        self.holding = self._infer_holding(world, opening) if holding is None else bool(holding)
        # judged every step (the baton's hold clock runs in its judge), the first outcome kept
        decided = self.judge(world, t)
        if self.outcome is None and decided is not None:
            self.outcome, self.outcome_t = decided, round(t, 4)
        return {"task": self.task, "t": round(t, 4),
                "time_left_s": round(max(self.criteria.time_limit - t, 0.0), 4),
                **self.measures(world, t), "holding": self.holding,
                "outcome": self.outcome, "outcome_t": self.outcome_t}

    def held_point(self, world: BatchedWorld) -> np.ndarray | None:
        return self.grip_point(world) if self.holding else None


class DoorWatch(TaskWatch):
    """Hinge and lever angles, the latch, the push door's frame line."""

    def reset(self) -> None:
        super().reset()
        self.latch_cleared = False
        self.max_hinge = 0.0

    def grip_point(self, world):
        return world.scene_sensor(HANDLE_POS_SENSOR)[0]

    def measures(self, world, t):
        door: DoorConfig = self.scene
        hinge = float(world.object_qpos(HINGE_JOINT)[0])
        lever = float(world.object_qpos(HANDLE_JOINT)[0])
        past = lever > door.latch_clear_angle
        self.latch_cleared |= past and hinge > self.cfg.unlatched_hinge
        self.max_hinge = max(self.max_hinge, hinge)
        out = {"hinge_rad": round(hinge, 4), "max_hinge_rad": round(self.max_hinge, 4),
               "open_angle_rad": self.criteria.open_angle, "lever_rad": round(lever, 4),
               "latch_clear_angle_rad": round(door.latch_clear_angle, 4),
               "lever_past_latch": bool(past), "latch_cleared": bool(self.latch_cleared)}
        if door.push:
            out["through_doorway"] = door_task.past_frame_line(
                door, world.signals().base_pos_world[0])
        return out

    def judge(self, world, t):
        door: DoorConfig = self.scene
        if world.object_qpos(HINGE_JOINT)[0] >= self.criteria.open_angle and (
                not door.push or door_task.past_frame_line(door,
                                                           world.signals().base_pos_world[0])):
            return "success"
        return failure(world, self.criteria, t, self.held_point(world))


class FanWatch(TaskWatch):
    """The knob's angle and detent."""

    def reset(self) -> None:
        super().reset()
        self.max_knob = 0.0

    def grip_point(self, world):
        return world.scene_sensor(KNOB_POS_SENSOR)[0]

    def measures(self, world, t):
        fan: FanConfig = self.scene
        knob = float(world.object_qpos(KNOB_JOINT)[0])
        self.max_knob = max(self.max_knob, knob)
        return {"knob_rad": round(knob, 4), "max_knob_rad": round(self.max_knob, 4),
                "detent": int(math.floor(knob / fan.detent_pitch + 0.5)),
                "detent_pitch_rad": round(fan.detent_pitch, 4),
                "success_angle_rad": round(self.criteria.success_angle(fan), 4),
                "seated": bool(knob >= self.criteria.success_angle(fan))}

    def judge(self, world, t):
        if world.object_qpos(KNOB_JOINT)[0] >= self.criteria.success_angle(self.scene):
            return "success"
        return failure(world, self.criteria, t, self.held_point(world))


class BatonWatch(TaskWatch):
    """Whether the baton is held, for how long, and the longest hold (tasks.baton.Judge)."""

    def reset(self) -> None:
        super().reset()
        self._judge = baton_task.Judge(self.scene, self.criteria)

    def grip_point(self, world):
        from wlm.sim.scenes.baton import BATON_POS_SENSOR

        return world.scene_sensor(BATON_POS_SENSOR)[0]

    def _infer_holding(self, world, opening):
        if opening >= self.cfg.closed_below:
            return False
        return self.holding or self._judge.off_axis(world) <= self.criteria.grasp_distance

    def measures(self, world, t):
        j = self._judge
        since = j.held_since  # set by this step's judge call while held
        return {"held": since is not None,
                "held_for_s": round(t - since, 4) if since is not None else 0.0,
                "longest_hold_s": round(j.longest_hold, 4),
                "hold_needed_s": self.criteria.hold_time,
                "off_axis_m": round(float(j.off_axis(world)), 4)}

    def judge(self, world, t):
        return self._judge(world, t, self.holding)


def task_watch(task: str, scene, criteria: TaskCriteria, cfg: WatchConfig | None = None
               ) -> TaskWatch:
    """The watch of a task by its `wlm task` name (door, door_push, fan, baton)."""
    if isinstance(scene, DoorConfig):
        return DoorWatch(task, scene, criteria, cfg)
    if isinstance(scene, FanConfig):
        return FanWatch(task, scene, criteria, cfg)
    if isinstance(scene, BatonConfig):
        return BatonWatch(task, scene, criteria, cfg)
    raise TypeError(f"no task watch for a scene of type {type(scene).__name__}")
