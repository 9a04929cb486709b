"""`wlm bench train`: env-steps/s of whole training iterations next to the physics limit.

Each repeat runs one training iteration (collect + update) of a config and then replays, with
one raw `mujoco.rollout` call on the same models, threads and worlds, the controls that the
iteration applied, from the physics state it started in (sim.benchmark.replay_seconds): the
physics-only cost of the same steps. The two sides alternate, so machine noise hits both alike;
the ratio is reported per repeat (median, min, max). The iteration's time is split into physics
(inside mujoco.rollout), env Python (observation, rewards, randomisation around it), inference
and storage (the rest of collect) and update.

The replay is open-loop: worlds that fell and were reset during the iteration roll on from where
they were instead, which costs about the same physics.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from sim.benchmark import replay_seconds

from .config import read_config_file
from .trainer import TrainConfig, Trainer


@dataclass(frozen=True)
class TrainBenchmark:
    config: str
    n_envs: int
    steps_per_env: int
    n_threads: int
    repeats: int
    train_env_steps_per_s: float  # median over repeats, collect + update
    raw_env_steps_per_s: float  # median, the same steps replayed by raw mujoco.rollout
    ratio: float  # median of the per-repeat ratios train / raw
    ratio_min: float
    ratio_max: float
    split: dict[str, float]  # median share of an iteration: physics, env_python, inference, update
    iteration_s: float  # median wall time of one iteration

    def as_dict(self) -> dict:
        return asdict(self)


def run(config: str | Path, repeats: int = 5, warmup: int = 1, n_envs: int | None = None,
        init_from: str | Path | None = None, n_threads: int | None = None) -> TrainBenchmark:
    """Benchmark the training config at `config` (a `wlm train` YAML/JSON) with `n_threads`
    physics threads and the update on as many (None: every core, whatever the config says: a
    recipe pinned to one thread to share the machine would otherwise time one core)."""
    cfg = TrainConfig.from_dict(read_config_file(config))
    threads = n_threads or os.cpu_count() or 1
    run_changes = {"init_from": str(init_from) if init_from else None, "iterations": 10**9,
                   "update_threads": threads}
    env_changes = {"n_threads": threads, **({"n_envs": n_envs} if n_envs else {})}
    cfg = cfg.replace(run=run_changes, env=env_changes)
    if cfg.ppo.freeze_actor_iterations:  # an update of the whole learner, as in steady state
        cfg = replace(cfg, ppo=replace(cfg.ppo, freeze_actor_iterations=0))
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "bench", progress=False)
        try:
            return _measure(trainer, str(config), repeats, warmup)
        finally:
            trainer.close()


def _measure(trainer: Trainer, name: str, repeats: int, warmup: int) -> TrainBenchmark:
    env, alg = trainer.env, trainer.alg
    world = env.env.world
    steps = env.num_envs * alg.cfg.num_steps_per_env
    rows = []
    for r in range(warmup + repeats):
        world.start_control_log()
        phys0, sim0 = world.physics_seconds, env.sim_seconds
        stats = trainer.iteration()
        collect, update = stats["perf/collect_s"], stats["perf/update_s"]
        start, controls = world.stop_control_log()
        raw = replay_seconds(world, start, controls)
        if r < warmup:
            continue
        physics = world.physics_seconds - phys0
        env_s = env.sim_seconds - sim0
        total = collect + update
        rows.append({"train": steps / total, "raw": steps / raw, "ratio": raw / total,
                     "iteration_s": total, "physics": physics / total,
                     "env_python": (env_s - physics) / total,
                     "inference": (collect - env_s) / total, "update": update / total})
    med = {k: float(np.median([row[k] for row in rows])) for k in rows[0]}
    return TrainBenchmark(
        config=name, n_envs=env.num_envs, steps_per_env=alg.cfg.num_steps_per_env,
        n_threads=world.n_threads, repeats=repeats, train_env_steps_per_s=med["train"],
        raw_env_steps_per_s=med["raw"], ratio=med["ratio"],
        ratio_min=float(min(row["ratio"] for row in rows)),
        ratio_max=float(max(row["ratio"] for row in rows)),
        split={k: med[k] for k in ("physics", "env_python", "inference", "update")},
        iteration_s=med["iteration_s"])
