"""The tasks by name: what `wlm task`, `wlm teleop --scene` and the task experiments know of each.

A `Task` holds the scene's config before the per-seed draws, the draws, the criteria, the
operator's episode runner, the readout (a tasks.watch.TaskWatch) and how its criteria and
progress read in the summary. A new task is its scene, criteria and operator plus one
`register_task(name, Task(...))`.

Episode k of a run with seed S draws its scene and the robot's initial state from the k-th child
of `SeedSequence(S)` (`episode_seeds`), so runs with more episodes extend runs with fewer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from wlm.sim.disturbances import NOMINAL, Disturbance
from wlm.sim.registry import Registry
from wlm.sim.scenes.baton import BatonConfig, BatonRandomization, baton_model
from wlm.sim.scenes.door import DoorConfig, DoorRandomization, door_model
from wlm.sim.scenes.fan import FanConfig, FanRandomization, fan_model
from wlm.tasks import baton as baton_task
from wlm.tasks import door as door_task
from wlm.tasks import fan as fan_task
from wlm.tasks.episode import EpisodeResult, TaskCriteria
from wlm.tasks.watch import TaskWatch, task_watch


@dataclass(frozen=True)
class Task:
    """What `wlm task` needs of one task: its scene before the per-seed draws, the draws, the
    criteria, the episode runner, and how its criteria and progress read in the summary."""

    base: Any  # the scene's config dataclass
    randomization: Any  # its per-seed draws: .sample(rng, base) -> config
    criteria: TaskCriteria
    run: Callable[..., EpisodeResult]  # (controller, config, seed, criteria=, on_step=)
    criteria_summary: Callable[[Any], dict]  # of the base config
    peak_name: str  # the row's name of EpisodeResult.peak
    progress: str  # progress line's note, formatted with the peak
    camera: bool = False  # its runner takes `figures=` (tasks.baton.CameraFigures)
    model: Callable[[Any], Any] | None = None  # config -> the scene's MuJoCo model (for teleop)
    # the operator's phases in which it means to hold the part (the recordings' drop test)
    holding_phases: tuple[str, ...] = ()
    # (task name, scene config, criteria) -> the step-by-step readout of teleop and recordings
    watch: Callable[..., TaskWatch] = task_watch
    help: str = ""  # one line for the CLI's help

    def make_watch(self, name: str, scene) -> TaskWatch:
        """The watch of an episode of this task (registered as `name`) in `scene`."""
        return self.watch(name, scene, self.criteria)

    def scene_model(self, seed: int = 0):
        """The MuJoCo model of this task's scene as episode 0 of `seed` draws it."""
        return self.model(self.scene_config(seed))

    def scene_config(self, seed: int = 0):
        """The scene's config as episode 0 of `seed` draws it."""
        scene_rng, _ = episode_seeds(seed, 1)[0]
        return self.randomization.sample(scene_rng, self.base)

    def episode(self, controller, draws: tuple[np.random.Generator, int], on_step=None,
                figures: list | None = None, disturbance: Disturbance = NOMINAL,
                on_reset=None) -> tuple[Any, EpisodeResult]:
        """(scene, result) of one episode with `draws` = (scene generator, world seed) from
        `episode_seeds`, under `disturbance` (sim.disturbances); the camera tasks add their
        frames' figures to `figures`."""
        scene_rng, world_seed = draws
        scene = self.randomization.sample(scene_rng, self.base)
        extra = {"figures": [] if figures is None else figures} if self.camera else {}
        return scene, self.run(controller, scene, world_seed, criteria=self.criteria,
                               on_step=on_step, disturbance=disturbance, on_reset=on_reset,
                               **extra)


def _door_criteria(base: DoorConfig) -> dict:
    c = door_task.DoorCriteria()
    return {"open_angle_rad": c.open_angle, "time_limit_s": c.time_limit,
            "base_past_frame_line": base.push}


def _fan_criteria(base: FanConfig) -> dict:
    c = fan_task.FanCriteria()
    return {"knob_angle_rad": round(c.success_angle(base), 4),
            "detent_pitch_rad": round(base.detent_pitch, 4), "time_limit_s": c.time_limit}


def _baton_criteria(base: BatonConfig) -> dict:
    c = baton_task.BatonCriteria()
    return {"hold_s": c.hold_time, "grasp_distance_m": c.grasp_distance,
            "moving_speed_m_s": c.moving_speed, "time_limit_s": c.time_limit}


TASKS: Registry[Task] = Registry("task")


def register_task(name: str, task: Task, replace: bool = False) -> Task:
    """Offer `task` as `wlm task <name>`, `wlm teleop --scene <name>` and to the experiments."""
    return TASKS.register(name, task, replace=replace)


_DOOR = dict(randomization=DoorRandomization(), criteria=door_task.DoorCriteria(),
             run=door_task.run_episode, criteria_summary=_door_criteria, peak_name="max_hinge",
             progress="door opened {:.2f} rad", model=door_model,
             holding_phases=door_task.LEVER.holding_phases)
register_task("door", Task(DoorConfig(), **_DOOR, help="pull the door open"))
# the push door is a common 0.8 m one, so that the 0.38 m wide robot passes it at about 0.7 rad
register_task("door_push", Task(DoorConfig(push=True, width=0.8), **_DOOR,
                               help="push the door open and drive through"))
register_task("fan", Task(FanConfig(), FanRandomization(), fan_task.FanCriteria(),
                          fan_task.run_episode, _fan_criteria, "max_knob",
                          "knob turned {:.2f} rad", model=fan_model,
                          holding_phases=fan_task.KNOB.holding_phases,
                          help="turn the fan's knob to its next detent"))
register_task("baton", Task(BatonConfig(), BatonRandomization(), baton_task.BatonCriteria(),
                            baton_task.run_episode, _baton_criteria, "longest_hold",
                            "held {:.2f} s at longest", camera=True, model=baton_model,
                            holding_phases=baton_task.HOLDING,
                            help="chase the moving baton by the gripper camera and hold it"))


def episode_seeds(seed: int, episodes: int) -> list[tuple[np.random.Generator, int]]:
    """(scene generator, world seed) of each episode."""
    out = []
    for child in np.random.SeedSequence(seed).spawn(episodes):
        door_ss, world_ss = child.spawn(2)
        out.append((np.random.default_rng(door_ss), int(world_ss.generate_state(1)[0])))
    return out
