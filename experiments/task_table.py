"""`wlm experiment tasks`: every task scene for every controller, success and time, plus one
filmstrip per task.

Config (TOML, see experiments/configs/tasks.toml):

    kind = "tasks"
    episodes = 100                 # seeded episodes per task and controller
    seed = 0
    episodes_per_shard = 10
    tasks = ["door", "door_push", "fan", "baton"]
    disturbances = ["nominal"]     # sim.disturbances cases or key=value specs (default nominal)
    filmstrip_controller = "wbc"   # whose episode 0 of each task is rendered
    [[controllers]]
    label = "WBC"
    controller = "wbc"             # wbc | policy | hybrid
    checkpoint = ""                # policy / hybrid ("" = shipped policy)

Each (task, disturbance, controller) triple is a cell: its summary JSON and per-episode CSV.
A supervisor's cells also give the share of steps with the WBC on each layer and the episodes
in which each reason (a monitor's trip, a measured delay) moved a layer.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wlm.tasks.episode import OUTCOMES

from .experiment_paths import repository_path
from .filmstrip import FilmstripRecorder
from .run_folder import RunFolder
from .shards import Backend
from .tables import markdown_table, write_csv
from .task import TASKS, TaskSharding, episode_seeds, run_task

COLUMNS = ["task", "disturbance", "controller", "episodes", "success_pct", "time_median_s",
           "time_mean_s", *OUTCOMES[1:], "base_wbc_pct", "arm_wbc_pct", "switched_by"]


def run_cell(folder: RunFolder, task: str, spec: dict, episodes: int, seed: int,
             sharding: TaskSharding, progress: bool, disturbance: str = "nominal") -> dict:
    # nominal cells keep the names they had before the disturbance axis
    name = (f"{task}__{spec['label']}" if disturbance == "nominal"
            else f"{task}__{disturbance}__{spec['label']}")
    if folder.cell_done(name):
        return {"disturbance": disturbance, **folder.cell_summary(name)}
    ckpt = spec.get("checkpoint") or None
    ckpt = repository_path(ckpt) if ckpt else None
    summary = run_task(task, spec["controller"], episodes, seed, ckpt, sharding=sharding,
                       parts=folder.cell_path(name, ".parts"),
                       progress=(lambda _: None) if progress else None, disturbance=disturbance)
    rows = summary.pop("rows")
    write_csv(folder.cell_path(name, ".csv"),
              {k: np.array([r[k] for r in rows], dtype=object) for k in rows[0] if k != "scene"})
    shares = {}
    if "base_wbc_share" in summary:
        reasons: dict[str, int] = {}
        for r in rows:
            for why in r.get("switched_by", []):
                reasons[why] = reasons.get(why, 0) + 1
        shares = {"base_wbc_pct": 100.0 * summary["base_wbc_share"],
                  "arm_wbc_pct": 100.0 * summary["arm_wbc_share"],
                  "switched_by": ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "-"}
    row = {"task": task, "disturbance": disturbance, "controller": spec["label"],
           "episodes": summary["episodes"], "success_pct": 100.0 * summary["success_rate"],
           "time_median_s": summary["time_to_success_median_s"] or float("nan"),
           "time_mean_s": summary["time_to_success_mean_s"] or float("nan"),
           **summary["failures"], **shares, "summary": summary}
    folder.finish_cell(name, row)
    shutil.rmtree(folder.cell_path(name, ".parts"), ignore_errors=True)
    return row


def filmstrip(folder: RunFolder, task: str, controller: str, seed: int) -> Path:
    """Episode 0 of `task` for `controller`, rendered as a filmstrip PNG in the run folder."""
    from wlm.experiments.evaluate import build_controller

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
    disturbances = list(config.get("disturbances", ["nominal"]))
    from wlm.sim.disturbances import disturbance as named_disturbance

    for d in disturbances:
        named_disturbance(d)  # an unknown case stops here, before any cell
    sharding = TaskSharding(int(config.get("episodes_per_shard", 10)), backend)
    folder = RunFolder.open(out, {**config, "episodes": episodes})
    cells = [(t, d, c) for t in tasks for d in disturbances for c in controllers]
    rows = [run_cell(folder, t, c, episodes, seed, sharding, progress, d)
            for t, d, c in tqdm(cells, desc="cells", unit="cell", disable=not progress)]
    columns = [c for c in COLUMNS if any(c in r for r in rows)]
    text = ("Success rate [%], time to success [s] and failures by cause, "
            f"{episodes} seeded episodes per task, disturbance and controller (seed {seed}); "
            "for the hybrid, the share of steps with the WBC on the base and on the arm, and "
            "in how many episodes each reason moved a layer to the WBC (a monitor) or the "
            "base to the policy (delay)\n\n"
            + markdown_table(rows, columns) + "\n")
    folder.write("summary.md", text)
    write_csv(folder.path / "summary.csv",
              {c: np.array([r.get(c, "") for r in rows], dtype=object) for c in columns})
    who = config.get("filmstrip_controller", "wbc")
    for task in tasks:
        echo(f"plot: {filmstrip(folder, task, who, seed)}")
    echo(f"results in {folder.path}")
    return folder.path
