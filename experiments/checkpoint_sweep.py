"""The paper's test on a training run's checkpoints: how a policy's figures grew with training time.

    python -m wlm.experiments.checkpoint_sweep runs/scratch [runs/other ...] -o OUT [-n 16]
        [--every 250] [--start 250] [-d nominal -d payload_1kg ...]

For each run folder, the checkpoints at iterations start, start + every, ... (and the last) are
scored with `wlm eval`'s protocol under each disturbance case (`-d`, sim.disturbances; default
nominal); OUT/checkpoints_eval.json holds the rows (iteration, env steps, minutes since the
run's start by the checkpoint's file time, case, falls, vx/wz RMSE, gripper median) and
OUT/progress_<figure>.png plots them against the minutes (one curve per run and case).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from wlm.learning.atomic_files import atomic_write_text

from wlm.sim.disturbances import disturbance

from .evaluate import evaluate
from .plots import save_curves

FIGURES = {"vx_rmse": "vx RMSE [m/s]", "wz_rmse": "yaw-rate RMSE [rad/s]",
           "gripper_err_median_m": "gripper error, median [m]", "falls_pct": "falls [%]"}


def checkpoints(run: Path, every: int, start: int | None = None) -> list[tuple[int, Path]]:
    """(iteration, path) of the run's checkpoints at `start` + k `every` (start: `every`), and
    its last."""
    start = every if start is None else start
    found = sorted((int(m.group(1)), p) for p in (run / "checkpoints").glob("it_*.pt")
                   if (m := re.fullmatch(r"it_(\d+)\.pt", p.name)))
    if not found:
        raise FileNotFoundError(f"{run}: no checkpoints/it_*.pt")
    return [(i, p) for i, p in found
            if (i >= start and (i - start) % every == 0) or (i, p) == found[-1]]


def sweep(run: Path, episodes: int, every: int, seed: int, start: int | None = None,
          cases: tuple[str, ...] = ("nominal",)) -> list[dict]:
    config = json.loads((run / "config.json").read_text())
    steps_per_iteration = config["env"]["n_envs"] * config["ppo"]["num_steps_per_env"]
    t_start = (run / "config.json").stat().st_mtime
    rows = []
    for it, path in checkpoints(run, every, start):
        for case in cases:
            summary, _ = evaluate("policy", repetitions=episodes, seed=seed, checkpoint=path,
                                  progress=False, n_threads=1, disturbance=disturbance(case))
            rows.append({"iteration": it, "env_steps": it * steps_per_iteration,
                         "minutes": round((path.stat().st_mtime - t_start) / 60, 1),
                         "case": case, **{k: summary[k] for k in FIGURES}})
            print(run.name, rows[-1], flush=True)
    return rows


def _seed(text: str) -> int:
    """An integer in [0, 2**63): what numpy's generators take."""
    from wlm.experiments.cli_options import SEED_MAX

    value = int(text)
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed is an integer in [0, 2**63), got {value}")
    return value


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("-o", "--out", type=Path, required=True)
    ap.add_argument("-n", "--episodes", type=int, default=16, help="episodes per velocity case")
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--start", type=int, default=None, help="first iteration (default: --every)")
    ap.add_argument("--seed", type=_seed, default=3)
    ap.add_argument("-d", "--disturbance", action="append", dest="cases",
                    help="disturbance case (sim.disturbances name or key=value list; repeatable)")
    args = ap.parse_args(argv)
    cases = tuple(args.cases or ("nominal",))
    results = {run.name: sweep(run, args.episodes, args.every, args.seed, args.start, cases)
               for run in args.runs}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "checkpoints_eval.json", json.dumps(results, indent=1))
    plot(results, args.out)


def plot(results: dict[str, list[dict]], out: Path) -> list[Path]:
    paths = []
    for key, label in FIGURES.items():
        curves = {}
        for name, rows in results.items():
            cases = list(dict.fromkeys(r.get("case", "nominal") for r in rows))
            for case in cases:
                sel = [r for r in rows if r.get("case", "nominal") == case]
                tag = name if len(cases) == 1 else f"{name} ({case})"
                curves[tag] = [(np.array([r["minutes"] for r in sel]),
                                np.array([r[key] for r in sel]))]
        paths.append(save_curves(curves, label, f"{label} over training", out / f"progress_{key}.png",
                                 xlabel="minutes of training"))
    return paths


if __name__ == "__main__":
    main()
