"""The task-command library (sim.rollout.CommandStreams): what the task operators command, step
by step, harvested from seeded whole-body-controller task episodes.

Episode k of task T is episode k of `wlm task T -c wbc --seed S` (experiments.task's seeds), so
the library is a pure function of (tasks, episodes per task, seed, controller) and is never
committed: `wlm bc` rebuilds a missing one from its config's `task_streams` (the smallest place
that needs it, and `wlm bc` has the expert at hand), and

    python -m wlm.experiments.task_commands -o runs/task_commands.npz --episodes 16 --seed 0

builds one explicitly. Each row is the command vector the operator sent at that control step
(sim.layout: vx [m/s], wz [rad/s], the gripper target in the arm frame [m], its rotation vector
in the yaw frame [rad]) and its gripper opening in [0, 1], as the world held them while the
controller acted (float32).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # the baton's operator sees through a camera

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from wlm.learning.atomic_files import atomic_path
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.rollout import CommandStreams, StreamLibraryError, TaskStreams

DEFAULT_TASKS = ("door", "door_push", "fan", "baton")


def harvest(tasks: Sequence[str] = DEFAULT_TASKS, episodes: int = 16, seed: int = 0,
            controller: str = "wbc", echo: Callable[[str], None] | None = None
            ) -> CommandStreams:
    """The streams of episodes 0 .. episodes - 1 of each task under `controller`, seeded as
    `wlm task T -c controller --seed seed`."""
    from wlm.experiments.evaluate import build_controller
    from wlm.experiments.task import TASKS, episode_seeds

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown task(s) {', '.join(unknown)}; one of {', '.join(TASKS)}")
    commands, gripper, names, outcomes, dts = [], [], [], [], set()
    for task in tasks:
        ctrl = build_controller(controller, 1, None)
        for k, draws in enumerate(episode_seeds(seed, episodes)):
            rows: list[np.ndarray] = []
            opening: list[float] = []

            def on_step(world, operator, rows=rows, opening=opening) -> None:
                # after the step: the world still holds the command the controller acted on
                rows.append(world.commands[0])
                opening.append(float(world.gripper_opening[0]))
                dts.add(round(float(world.control_dt), 9))

            _, res = TASKS[task].episode(ctrl, draws, on_step=on_step)
            commands.append(np.asarray(rows, np.float32))
            gripper.append(np.asarray(opening, np.float32))
            names.append(task)
            outcomes.append(res.outcome)
            if echo is not None:
                echo(f"{task} episode {k}: {res.outcome}, {len(rows)} steps")
    if len(dts) != 1:
        raise RuntimeError(f"task episodes stepped at several control periods {sorted(dts)}")
    starts = np.concatenate([[0], np.cumsum([len(c) for c in commands])]).astype(np.int64)
    meta = {"tasks": list(tasks), "episodes_per_task": episodes, "seed": seed,
            "controller": controller, "outcomes": outcomes, "spec_hash": DEFAULT_SPEC.hash()}
    return CommandStreams(np.concatenate(commands), np.concatenate(gripper), starts,
                          np.array(names), dts.pop(), meta)


def save(streams: CommandStreams, path: str | Path) -> Path:
    """Write the library to `path` (.npz) whole or not at all."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"the library is an .npz file, got {path}")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:  # a file object: np.savez would append .npz to a name
            np.savez_compressed(f, **streams.arrays())
    return path


def matches(streams: CommandStreams, cfg: TaskStreams) -> str | None:
    """None when the library is what `cfg` would build, else what differs."""
    m = streams.meta
    want = {"episodes_per_task": cfg.episodes_per_task, "seed": cfg.seed,
            "spec_hash": DEFAULT_SPEC.hash()}
    diff = [f"{k} {m.get(k)!r} (the config: {v!r})" for k, v in want.items() if m.get(k) != v]
    missing = [t for t in cfg.tasks if t not in m.get("tasks", [])]
    if missing:
        diff.append(f"no {', '.join(missing)} streams")
    return "; ".join(diff) or None


def ensure(cfg: TaskStreams | None, echo: Callable[[str], None] = print,
           controller: str = "wbc") -> None:
    """Build `cfg`'s library when it is asked for and missing; refuse one made otherwise."""
    if cfg is None or not cfg.enabled:
        return
    path = Path(cfg.path)
    if path.exists():
        diff = matches(CommandStreams.load(path), cfg)
        if diff:
            raise StreamLibraryError(f"{path} was built otherwise than task_streams asks: "
                                     f"{diff}; remove it to rebuild, or name another path")
        return
    tasks = tuple(cfg.tasks) or DEFAULT_TASKS
    echo(f"building the task-command library {path}: {cfg.episodes_per_task} {controller} "
         f"episodes of {', '.join(tasks)} (seed {cfg.seed})")
    save(harvest(tasks, cfg.episodes_per_task, cfg.seed, controller), path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wlm.experiments.task_commands",
                                 description="Harvest the task operators' command streams from "
                                 "seeded WBC task episodes into a library file (.npz).")
    ap.add_argument("-o", "--out", type=Path, default=Path(TaskStreams().path))
    ap.add_argument("--episodes", type=int, default=16, help="episodes per task")
    ap.add_argument("--seed", type=int, default=0, help="the `wlm task --seed` of the episodes")
    ap.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    ap.add_argument("--controller", default="wbc")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        ap.error("--episodes must be >= 1 and --seed >= 0")
    if args.out.suffix != ".npz":
        ap.error(f"--out must name an .npz file, got {args.out}")
    try:
        streams = harvest(args.tasks, args.episodes, args.seed, args.controller, echo=print)
    except ValueError as exc:
        ap.error(str(exc))
    save(streams, args.out)
    print(f"{len(streams.task)} streams, {len(streams.commands)} steps -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
