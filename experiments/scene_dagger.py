"""DAgger in the task scenes: the learner's own episodes of the registered tasks, each step
labelled by the whole-body controller (`learning.bc.SceneDaggerConfig`).

The plain worlds of the cloning rollouts replay the task operators' commands but have no lever,
knob or baton; here the part pushes back on the hand, and the expert's label says how the arm
holds on where the learner's sags. An episode is recorded as `wlm task T --record-dataset`
records it (`learning.recording`) into a temporary folder and relabelled from there with the
expert following the episode in order (its filters as in the episode), so the labels are the
ones `wlm bc --data` gives a recording.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

from wlm.learning.bc import SceneDaggerConfig, Transitions
from wlm.learning.policy import DeployedPolicy, PolicyController, deployed_loops
from wlm.learning.recording import recording_transitions

from .task import task_episodes
from .task_registry import TASKS


class TaskSceneRollouts:
    """`learning.bc.SceneRollouts` for `cfg`: called with the learner's model, its action
    scaling and the round index, it returns the labelled steps and each task's success rate
    (`scenes/<task>_success`)."""

    def __init__(self, cfg: SceneDaggerConfig, expert_factory: Callable,
                 echo: Callable[[str], None] = print):
        unknown = [t for t in cfg.tasks if t not in TASKS]
        if unknown:
            raise ValueError(f"dagger.scenes.tasks: {TASKS.unknown(unknown[0])}")
        self.cfg, self.expert_factory, self.echo = cfg, expert_factory, echo

    def learner(self, model, scaling) -> PolicyController:
        """The learner as `wlm task -c policy` deploys it."""
        return PolicyController(DeployedPolicy(model), scaling, **deployed_loops())

    def __call__(self, model, scaling, round_index: int) -> tuple[Transitions, dict[str, float]]:
        ctrl = self.learner(model, scaling)
        seed = self.cfg.seed + round_index
        figures: dict[str, float] = {}
        with tempfile.TemporaryDirectory(prefix="scene-dagger-") as tmp:
            folders = []
            for task in self.cfg.tasks:
                folder = Path(tmp) / task
                rows, _ = task_episodes(task, "policy", None, seed, 0,
                                        self.cfg.episodes_per_task, record_dataset=folder,
                                        acting=ctrl)
                figures[f"scenes/{task}_success"] = (
                    sum(r["outcome"] == "success" for r in rows) / len(rows))
                folders.append(folder)
            data = recording_transitions(folders, self.expert_factory, echo=self.echo)
        return data, figures
