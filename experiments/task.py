"""`wlm task`: seeded episodes of a task scene for one controller, success rate and failures.

Episode k of a run with seed S draws its door (sim.scenes.door.DoorRandomization) and the robot's
initial state from the k-th child of `SeedSequence(S)`, so runs with more episodes extend runs
with fewer, episode for episode.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from sim.scenes.door import DoorConfig, DoorRandomization
from sim.tasks.door import OUTCOMES, DoorCriteria, EpisodeResult, run_episode

# each task's door before the per-seed draws; the push door is a common 0.8 m one, so that the
# 0.38 m wide robot passes it at about 0.7 rad
TASKS: dict[str, DoorConfig] = {"door": DoorConfig(), "door_push": DoorConfig(push=True, width=0.8)}


def episode_seeds(seed: int, episodes: int) -> list[tuple[np.random.Generator, int]]:
    """(door generator, world seed) of each episode."""
    out = []
    for child in np.random.SeedSequence(seed).spawn(episodes):
        door_ss, world_ss = child.spawn(2)
        out.append((np.random.default_rng(door_ss), int(world_ss.generate_state(1)[0])))
    return out


def run_task(task: str, controller: str = "wbc", episodes: int = 20, seed: int = 0,
             checkpoint: Path | None = None, record: Path | None = None,
             progress: Callable[[str], None] | None = None) -> dict:
    """Summary of `episodes` seeded episodes: success rate, time to success, failures by cause,
    and one row per episode."""
    from experiments.evaluate import build_controller

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; one of {', '.join(TASKS)}")
    base = TASKS[task]
    criteria = DoorCriteria()
    ctrl = build_controller(controller, 1, checkpoint)
    randomization = DoorRandomization()
    rows: list[dict] = []
    for k, (door_rng, world_seed) in enumerate(episode_seeds(seed, episodes)):
        door = randomization.sample(door_rng, base)
        recorder = _Recorder(record, controller) if record is not None and k == 0 else None
        res: EpisodeResult = run_episode(ctrl, door, world_seed, criteria=criteria,
                                         on_step=recorder)
        if recorder is not None:
            recorder.save()
        rows.append({"episode": k, "outcome": res.outcome, "time": round(res.time, 3),
                     "max_hinge": round(res.max_hinge, 4), "last_phase": list(res.phases)[-1],
                     "door": {key: round(v, 4) for key, v in asdict(door).items()
                              if isinstance(v, float) and getattr(randomization, key, None)}})
        if progress is not None:
            progress(f"episode {k}: {res.outcome} at {res.time:.2f} s "
                     f"(door opened {res.max_hinge:.2f} rad)")
    times = [r["time"] for r in rows if r["outcome"] == "success"]
    return {
        "task": task, "controller": controller, "episodes": episodes, "seed": seed,
        "criteria": {"open_angle_rad": criteria.open_angle, "time_limit_s": criteria.time_limit,
                     "base_past_frame_line": base.push},
        "success_rate": len(times) / episodes,
        "time_to_success_mean_s": float(np.mean(times)) if times else None,
        "time_to_success_median_s": float(np.median(times)) if times else None,
        "failures": {cause: sum(r["outcome"] == cause for r in rows) for cause in OUTCOMES[1:]},
        **({"record": str(record)} if record is not None else {}),
        "rows": rows,
    }


def format_task_summary(summary: dict) -> str:
    t = summary["time_to_success_mean_s"]
    lines = [f"task {summary['task']}, controller {summary['controller']}, "
             f"{summary['episodes']} episodes (seed {summary['seed']})",
             f"success rate      {100 * summary['success_rate']:.1f} %",
             f"time to success   " + (f"{t:.2f} s mean, {summary['time_to_success_median_s']:.2f}"
                                      " s median" if t is not None else "-"),
             "failures          " + ", ".join(f"{k} {v}" for k, v in summary["failures"].items())]
    if "record" in summary:
        lines.append(f"replay            {summary['record']}")
    return "\n".join(lines)


class _Recorder:
    """Draws every step of one episode into a meshcat animation, saved as offline HTML."""

    def __init__(self, path: Path, in_charge: str):
        self.path, self.in_charge = Path(path), in_charge
        self.meshcat = self.viewer = None

    def __call__(self, world, operator) -> None:
        if self.viewer is None:
            from hybrid.meshcat_server import start_meshcat
            from hybrid.viewer import RobotViewer

            self.meshcat = start_meshcat()
            self.viewer = RobotViewer(self.meshcat.vis, world.model)
            self.viewer.start_recording()
        who = "wbc" if self.in_charge == "wbc" else "policy"
        self.viewer.update(world.full_qpos[0], world.commands[0], who,
                           world.signals().arm_contact_force[0])

    def save(self) -> None:
        if self.viewer is None:
            return
        try:
            self.viewer.save_html(self.path)
        finally:
            self.meshcat.close()
