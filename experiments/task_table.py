"""`wlm experiment tasks`: every task scene for every controller, success and time, plus one
filmstrip per task.

Config (TOML, see experiments/configs/tasks.toml):

    kind = "tasks"
    episodes = 100                 # seeded episodes per task and controller
    seed = 0
    episodes_per_shard = 10
    tasks = ["door", "door_push", "fan", "baton"]
    filmstrip_controller = "wbc"   # whose episode 0 of each task is rendered
    [[controllers]]
    label = "WBC"
    controller = "wbc"             # wbc | policy | hybrid
    checkpoint = ""                # policy / hybrid ("" = shipped policy)

Each (task, controller) pair is a cell: its summary JSON and per-episode CSV.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sim.tasks.episode import OUTCOMES

from .experiment_paths import repository_path
from .filmstrip import FilmstripRecorder
from .run_folder import RunFolder
from .shards import Backend
from .tables import markdown_table, write_csv
from .task import TASKS, TaskSharding, episode_seeds, run_task

COLUMNS = ["task", "controller", "episodes", "success_pct", "time_median_s", "time_mean_s",
           *OUTCOMES[1:]]


def run_cell(folder: RunFolder, task: str, spec: dict, episodes: int, seed: int,
             sharding: TaskSharding, progress: bool) -> dict:
    name = f"{task}__{spec['label']}"
    if folder.cell_done(name):
        return folder.cell_summary(name)
    ckpt = spec.get("checkpoint") or None
    ckpt = repository_path(ckpt) if ckpt else None
    summary = run_task(task, spec["controller"], episodes, seed, ckpt, sharding=sharding,
                       parts=folder.cell_path(name, ".parts"),
                       progress=(lambda _: None) if progress else None)
    rows = summary.pop("rows")
    write_csv(folder.cell_path(name, ".csv"),
              {k: np.array([r[k] for r in rows], dtype=object) for k in rows[0] if k != "scene"})
    row = {"task": task, "controller": spec["label"], "episodes": summary["episodes"],
           "success_pct": 100.0 * summary["success_rate"],
           "time_median_s": summary["time_to_success_median_s"] or float("nan"),
           "time_mean_s": summary["time_to_success_mean_s"] or float("nan"),
           **summary["failures"], "summary": summary}
    folder.finish_cell(name, row)
    shutil.rmtree(folder.cell_path(name, ".parts"), ignore_errors=True)
    return row


def filmstrip(folder: RunFolder, task: str, controller: str, seed: int) -> Path:
    """Episode 0 of `task` for `controller`, rendered as a filmstrip PNG in the run folder."""
    from experiments.evaluate import build_controller

    path = folder.path / f"filmstrip_{task}.png"
    if path.exists():
        return path
    recorder = FilmstripRecorder()
    _, res = TASKS[task].episode(build_controller(controller, 1), episode_seeds(seed, 1)[0],
                                 on_step=recorder)
    return recorder.save(path, f"{task}, {controller}, episode 0 of seed {seed}: {res.outcome} "
                               f"at {res.time:.1f} s")


def run(config: dict, out: Path, progress: bool = True, echo=print,
        backend: Backend = Backend(), episodes: int | None = None) -> Path:
    episodes = int(episodes or config.get("episodes", 100))
    seed = int(config.get("seed", 0))
    tasks = list(config.get("tasks", list(TASKS)))
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown task(s) {unknown}; choose from {', '.join(TASKS)}")
    controllers = config.get("controllers") or []
    if not controllers:
        raise ValueError("the experiment config lists no [[controllers]]")
    sharding = TaskSharding(int(config.get("episodes_per_shard", 10)), backend)
    folder = RunFolder.open(out, {**config, "episodes": episodes})
    cells = [(t, c) for t in tasks for c in controllers]
    rows = [run_cell(folder, t, c, episodes, seed, sharding, progress)
            for t, c in tqdm(cells, desc="cells", unit="cell", disable=not progress)]
    text = ("Success rate [%], time to success [s] and failures by cause, "
            f"{episodes} seeded episodes per task and controller (seed {seed})\n\n"
            + markdown_table(rows, COLUMNS) + "\n")
    folder.write("summary.md", text)
    write_csv(folder.path / "summary.csv",
              {c: np.array([r.get(c, "") for r in rows], dtype=object) for c in COLUMNS})
    who = config.get("filmstrip_controller", "wbc")
    for task in tasks:
        echo(f"plot: {filmstrip(folder, task, who, seed)}")
    echo(f"results in {folder.path}")
    return folder.path
