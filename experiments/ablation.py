"""Training ablations: curriculum, constraint critic and cloning phase on/off, over seeds.

Config (TOML, see experiments/configs/ablation.toml):

    kind = "ablation"
    seeds = [0, 1, 2]
    iterations = 60                 # AC-PPO / PPO iterations per run
    n_envs = 64
    bc_checkpoint = ""              # the cloned actor ("" = learning/policies/bc.pt)
    eval_repetitions = 4            # worlds per velocity case when scoring each final policy
    [[variants]]
    label = "AC-PPO"
    algo = "acppo"                  # acppo | ppo
    from_bc = true                  # start from the cloned actor (false: from scratch)
    curriculum = true               # false: targets drawn from the full range from the start

Each (variant, seed) is one cell: a `wlm train` run folder under <out>/runs/, its per-iteration
metrics, and the paper's simulation test of the final policy.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .comparison import run_cell, write_summary
from .experiment_paths import repository_path
from .plots import save_curves
from .run_folder import RunFolder

# per-iteration metrics drawn as learning curves: (key in metrics.jsonl, axis label, file)
CURVES = (("rollout/mean_step_reward", "mean reward per step", "reward"),
          ("policy/std_mean", "mean action noise std (normalised units)", "action_std"),
          ("cost/arm_joint_limit", "arm joint-limit cost per step [rad]", "cost_arm_joint_limit"),
          ("cost/arm_centroid_distance", "arm-base centroid distance [m]", "cost_centroid"),
          ("cost/arm_contact_force", "arm contact force [N]", "cost_contact_force"))


def _default_bc() -> str:
    from learning.policy import default_checkpoint

    return str(default_checkpoint().with_name("bc.pt"))


def train_config(variant: dict, config: dict, seed: int):
    """The finetune config file for runs from the cloned actor, the trainer's defaults (larger
    std and learning rate) from scratch; the same env settings for both."""
    from learning.config import read_config_file
    from learning.trainer import TrainConfig

    from_bc = bool(variant.get("from_bc", True))
    base = TrainConfig.from_dict(read_config_file(config.get("finetune_config",
                                                             "learning/policies/finetune.yaml")))
    run = {"algo": variant.get("algo", "acppo"), "iterations": int(config.get("iterations", 60)),
           "seed": seed, "checkpoint_every": int(config.get("checkpoint_every", 10))}
    if from_bc:
        run["init_from"] = (str(repository_path(config["bc_checkpoint"]))
                            if config.get("bc_checkpoint") else _default_bc())
        cfg = base.replace(run=run)
    else:
        cfg = TrainConfig(env=base.env).replace(run={**run, "init_from": None})
    cfg = cfg.replace(env={"n_envs": int(config.get("n_envs", base.env.n_envs))})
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


def run(config: dict, out: Path, progress: bool = True, echo=print) -> Path:
    from learning.trainer import Trainer

    folder = RunFolder.open(out, config)
    seeds = [int(s) for s in config.get("seeds", [0])]
    variants = config.get("variants") or []
    if not variants:
        raise ValueError("the ablation config lists no [[variants]]")
    rows, curves = [], {}
    for variant in variants:
        label = variant["label"]
        for seed in seeds:
            cell = f"{_slug(label)}__seed{seed}"
            run_dir = folder.path / "runs" / cell
            if not folder.cell_done(cell + "__train"):
                trainer = Trainer(train_config(variant, config, seed), run_dir, echo=echo,
                                  resume=(run_dir / "config.json").exists())
                try:
                    trainer.run()
                finally:
                    trainer.close()
                folder.finish_cell(cell + "__train", {"run_dir": str(run_dir)})
            metrics = read_metrics(run_dir)
            for key, _, _ in CURVES:
                curves.setdefault(key, {}).setdefault(label, []).append(_curve(metrics, key))
            spec = {"controller": "policy", "checkpoint": str(run_dir / "final.pt")}
            from sim.protocol import ProtocolConfig

            proto = ProtocolConfig(repetitions=int(config.get("eval_repetitions", 4)),
                                   steps=int(config.get("eval_steps", 500)), seed=seed)
            summary = run_cell(folder, f"{_slug(label)}_s{seed}", spec, "nominal", proto, False)
            summary["controller"], summary["seed"] = label, seed
            rows.append(summary)
    write_summary(folder, _mean_over_seeds(rows), extra=("falls_pct_range", "vx_rmse_range"))
    for key, ylabel, stem in CURVES:
        if any(len(x) for runs in curves.get(key, {}).values() for x, _ in runs):
            echo(f"plot: {save_curves(curves[key], ylabel, ylabel, folder.path / f'curve_{stem}.png')}")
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
