"""The scripted operators' phases as assists a person calls in the teleop page.

An assist is the task's own operator (tasks.door.DoorOperator, tasks.fan.FanOperator)
started at a phase the person names and run from the robot's state at that moment: it issues the
command each step, and follows the operator's own transitions (approach -> reach -> grasp ->
turn -> pull, ...) until the person stops it or overrides it (`stop`). The baton's operator
reads the gripper camera's detections (tasks.baton's camera loop), which the teleop session
does not run, so the baton scene offers no assists.
"""

from __future__ import annotations

from typing import Callable

from wlm.sim.scenes.door import DoorConfig
from wlm.sim.scenes.fan import FanConfig
from wlm.sim.world import BatchedWorld
from . import door as door_task
from . import fan as fan_task
from .operator import Command, PhaseOperator


class Assist:
    """One task's operator for world 0, started and stopped at any phase."""

    def __init__(self, make_operator: Callable[[BatchedWorld], PhaseOperator],
                 read: Callable, world: BatchedWorld, phases: tuple[str, ...] | None = None):
        """phases: those offered, in order (None: every phase of the operator)."""
        self.make_operator, self.read = make_operator, read
        self.op = make_operator(world)
        self.phases: tuple[str, ...] = phases or tuple(self.op.phases)
        self.active = False

    @property
    def phase(self) -> str | None:
        """The phase that issues the command now (None: not assisting)."""
        return self.op.phase_name if self.active else None

    def start(self, world: BatchedWorld, phase: str, t: float) -> None:
        """Run from `phase`, from the state now (`t` [s] since the episode start)."""
        if phase not in self.phases:
            raise ValueError(f"no assist phase {phase!r}; one of {', '.join(self.phases)}")
        self.op = self.make_operator(world)  # fresh phase state: nothing from an earlier run
        self.op.phase = self.op.phases[phase]
        self.op.phase.begin(self.read(world, t))
        self.active = True

    def stop(self) -> None:
        self.active = False

    def command(self, world: BatchedWorld, t: float) -> Command:
        """This step's command of the running phase (it may move on to the next)."""
        return self.op(self.read(world, t))


def task_assist(scene, world: BatchedWorld) -> Assist | None:
    """The assist of a task scene's config (None: the scene offers none)."""
    if isinstance(scene, DoorConfig):
        after = door_task.PUSH_PHASES if scene.push else (door_task.Pull,)
        phases = tuple(p.name for p in (*door_task.PHASES[:-1], *after))
        return Assist(lambda w: door_task.DoorOperator(scene, w), door_task.read, world, phases)
    if isinstance(scene, FanConfig):
        return Assist(lambda w: fan_task.FanOperator(scene, w), fan_task.read, world)
    return None
