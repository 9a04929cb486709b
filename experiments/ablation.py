"""Training ablations: curriculum, constraint critic and cloning phase on/off, over seeds.

Config (TOML, see experiments/configs/ablation.toml):

    kind = "ablation"
    seeds = [0, 1, 2]
    iterations = 60                 # AC-PPO / PPO iterations per run
    n_envs = 64
    bc_checkpoint = ""              # the cloned actor ("" = learning/policies/bc.pt)
    scratch_config = ""             # base training config of from-scratch variants ("" = the
                                    # trainer's defaults on the finetune's env settings)
    eval_repetitions = 4            # worlds per velocity case when scoring each final policy
    [[variants]]
    label = "AC-PPO"
    algo = "acppo"                  # acppo | ppo
    from_bc = true                  # start from the cloned actor (false: from scratch)
    curriculum = true               # false: targets drawn from the full range from the start

Each (variant, seed) is one cell: a `wlm train` run folder under <out>/runs/, its per-iteration
metrics, and the paper's simulation test of the final policy. The training cells run on the
experiment's backend (`--workers N`: N runs side by side, one process each); a run interrupted
at any point resumes from its last checkpoint.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from wlm.sim.protocol import ProtocolConfig

from .comparison import run_cell, write_summary
from .experiment_paths import repository_path
from .plots import save_curves, save_joint_exceedance
from .run_folder import RunFolder

# per-iteration metrics drawn as learning curves: (key in metrics.jsonl, axis label, file)
CURVES = (("rollout/mean_step_reward", "mean reward per step", "reward"),
          ("policy/std_mean", "mean action noise std (normalised units)", "action_std"),
          ("cost/arm_joint_limit", "arm joint-limit cost per step [rad]", "cost_arm_joint_limit"),
          ("cost/arm_centroid_distance", "arm-base centroid distance [m]", "cost_centroid"),
          ("cost/arm_contact_force", "arm contact force [N]", "cost_contact_force"))


def _default_bc() -> str:
    from wlm.learning.policy import default_checkpoint

    return str(default_checkpoint().with_name("bc.pt"))


def train_config(variant: dict, config: dict, seed: int):
    """The finetune config file for runs from the cloned actor; from scratch, the
    `scratch_config` file if the experiment names one, else the trainer's defaults (larger std
    and learning rate) on the finetune's env settings."""
    from wlm.learning.config import read_config_file
    from wlm.learning.train_config import TrainConfig

    def read(key: str, default: str) -> TrainConfig:
        return TrainConfig.from_dict(read_config_file(repository_path(config.get(key) or default)))

    from_bc = bool(variant.get("from_bc", True))
    base = read("finetune_config", "learning/policies/finetune.yaml")
    # one process a run: the cells train side by side, a core each
    run = {"algo": variant.get("algo", "acppo"), "iterations": int(config.get("iterations", 60)),
           "seed": seed, "checkpoint_every": int(config.get("checkpoint_every", 10)),
           "processes": 1}
    if from_bc:
        run["init_from"] = (str(repository_path(config["bc_checkpoint"]))
                            if config.get("bc_checkpoint") else _default_bc())
        cfg = base.replace(run=run)
    elif config.get("scratch_config"):
        cfg = read("scratch_config", "").replace(run={**run, "init_from": None})
    else:
        cfg = TrainConfig(env=base.env).replace(run={**run, "init_from": None})
    cfg = cfg.replace(env={"n_envs": int(config.get("n_envs", cfg.env.n_envs))})
    if not variant.get("curriculum", True):
        cur = cfg.env.curriculum
        flat = {"start_std": tuple(cur.max_std), "step": (0.0, 0.0, 0.0)}
        cfg = cfg.replace(env={"curriculum": {**_fields(cur), **flat}})
    return cfg


def _fields(cfg) -> dict:
    import dataclasses

    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def read_metrics(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _curve(metrics: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [m for m in metrics if key in m]
    x = np.array([m.get("iteration", i) for i, m in enumerate(rows)], float)
    return x, np.array([m[key] for m in rows], float)


def train_cell(cfg, run_dir: str, progress: bool) -> float:
    """One training run to its end (resumed if its folder holds one); returns its seconds."""
    from wlm.learning.trainer import Trainer

    t0 = time.perf_counter()
    trainer = Trainer(cfg, run_dir, resume=(Path(run_dir) / "config.json").exists(),
                      progress=progress, echo=lambda line: print(f"[{Path(run_dir).name}] {line}",
                                                                 flush=True))
    try:
        trainer.run()
    finally:
        trainer.close()
    return time.perf_counter() - t0


def _train_all(folder: RunFolder, config: dict, cells: list, backend, echo) -> None:
    """Trains every unfinished (variant, seed) cell, side by side on the backend's workers."""
    todo = [(cell, variant, seed) for cell, variant, seed in cells
            if not folder.cell_done(cell + "__train")]
    if not todo:
        return
    inline = min(backend.n_local(), len(todo)) == 1 and backend.ray is None

    def job_config(variant, seed):
        cfg = train_config(variant, config, seed)
        # runs side by side take one core each (the thread count changes nothing but the speed)
        return cfg if inline else cfg.replace(env={"n_threads": 1}, run={"update_threads": 1})

    jobs = [(k, (job_config(variant, seed), str(folder.path / "runs" / cell), inline))
            for k, (cell, variant, seed) in enumerate(todo)]
    echo(f"training {len(jobs)} run(s) on {backend.name}")
    for k, seconds in backend.map(train_cell, jobs):
        cell = todo[k][0]
        folder.finish_cell(cell + "__train", {"run_dir": str(folder.path / "runs" / cell),
                                              "train_seconds": seconds})
        echo(f"trained {cell} in {seconds / 60:.1f} min")


def run(config: dict, out: Path, progress: bool = True, echo=print, backend=None) -> Path:
    from .shards import Backend

    backend = backend or Backend(workers=1)
    folder = RunFolder.open(out, config)
    seeds = [int(s) for s in config.get("seeds", [0])]
    variants = config.get("variants") or []
    if not variants:
        raise ValueError("the ablation config lists no [[variants]]")
    cells = [(f"{_slug(v['label'])}__seed{seed}", v, seed) for v in variants for seed in seeds]
    _train_all(folder, config, cells, backend, echo)
    rows, curves = [], {}
    for cell, variant, seed in cells:
        label = variant["label"]
        run_dir = folder.path / "runs" / cell
        metrics = read_metrics(run_dir)
        for key, _, _ in CURVES:
            curves.setdefault(key, {}).setdefault(label, []).append(_curve(metrics, key))
        spec = {"controller": "policy", "checkpoint": str(run_dir / "final.pt")}
        proto = ProtocolConfig(repetitions=int(config.get("eval_repetitions", 4)),
                               steps=int(config.get("eval_steps", 500)), seed=seed)
        summary = run_cell(folder, f"{_slug(label)}_s{seed}", spec, "nominal", proto, False)
        summary["controller"], summary["seed"] = label, seed
        rows.append(summary)
    write_summary(folder, _mean_over_seeds(rows), extra=("falls_pct_range", "vx_rmse_range"))
    for key, ylabel, stem in CURVES:
        if any(len(x) for runs in curves.get(key, {}).values() for x, _ in runs):
            echo(f"plot: {save_curves(curves[key], ylabel, ylabel, folder.path / f'curve_{stem}.png')}")
    echo(f"plot: {save_joint_exceedance(rows, folder.path / 'arm_limit_exceedance.png')}")
    echo(f"results in {folder.path}")
    return folder.path


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label).strip("_")


def _mean_over_seeds(rows: list[dict]) -> list[dict]:
    """One row per variant: mean over seeds, with the spread (min-max) of falls and vx RMSE."""
    out = []
    for label in dict.fromkeys(r["controller"] for r in rows):
        group = [r for r in rows if r["controller"] == label]
        row = {"controller": label, "disturbance": f"{len(group)} seeds"}
        for key in group[0]:
            vals = [r[key] for r in group if isinstance(r.get(key), (int, float))]
            if vals and key not in ("seed",):
                row[key] = float(np.mean(vals))
        for key in ("falls_pct", "vx_rmse"):
            vals = [r[key] for r in group]
            row[f"{key}_range"] = f"{min(vals):.3g}-{max(vals):.3g}"
        out.append(row)
    return out
