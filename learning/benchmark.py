"""`wlm bench train`: env-steps/s of whole training iterations next to the physics limit.

Each repeat runs one training iteration (collect + update) of a config and then replays, with
one raw `mujoco.rollout` call on the same models, threads and worlds, the controls that the
iteration applied, from the physics state it started in (sim.benchmark.replay_seconds): the
physics-only cost of the same steps. The two sides alternate, so machine noise hits both alike;
the ratio is reported per repeat (median, min, max). The iteration's time is split into physics
(inside mujoco.rollout), env Python (observation, rewards, randomisation around it), inference
and storage (the rest of collect) and update.

The iteration runs from the config's own starting actor (`run.init_from`, e.g. the clone a
finetune starts from): an untrained actor drops the robots, and falling robots make both the
physics (contacts) and the resets dearer than in the run the config makes, which moves the ratio.

The replay is open-loop: worlds that fell and were reset during the iteration roll on from where
they were instead, which costs about the same physics.

A data-parallel config (`run.processes` > 1, learning.data_parallel) is timed on all its
processes, each on its share of the cores; the raw reference stays one `mujoco.rollout` call of
every process's worlds on all the cores (their start states, controls and model variations
gathered into one world of the whole batch), so the ratio compares with a one-process run's.

With `bound`, a second trainer of the same config on one core (one physics and one torch thread)
runs an iteration after each repeat. Splitting the work over more cores does not make it smaller,
so no schedule on `threads` cores can finish an iteration in less than 1/threads of that
single-core time: `ratio_bound` = threads x raw replay / single-core iteration is the most any
arrangement of this recipe's work (overlapped, pipelined, multi-process) could read.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from wlm.sim import SimConfig, make_world
from wlm.sim.benchmark import replay_seconds

from .config import read_config_file
from .train_config import TrainConfig
from .trainer import Trainer


@dataclass(frozen=True)
class TrainBenchmark:
    config: str
    init_from: str | None  # the actor the iterations start from (None: random weights)
    n_envs: int  # every process's worlds
    steps_per_env: int
    processes: int  # data-parallel processes (run.processes), n_envs / processes worlds each
    n_threads: int  # the cores in all: MuJoCo's threads of the raw replay
    repeats: int
    train_env_steps_per_s: float  # median over repeats, collect + update
    raw_env_steps_per_s: float  # median, the same steps replayed by raw mujoco.rollout
    ratio: float  # median of the per-repeat ratios train / raw
    ratio_min: float
    ratio_max: float
    split: dict[str, float]  # median share of an iteration: physics, env_python, inference, update
    iteration_s: float  # median wall time of one iteration
    # with bound=True (else None): the same iteration on one core, and the ratio no schedule of
    # that work on n_threads cores can beat
    single_core_iteration_s: float | None = None
    ratio_bound: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def run(config: str | Path, repeats: int = 5, warmup: int = 1, n_envs: int | None = None,
        init_from: str | Path | None = None, n_threads: int | None = None,
        bound: bool = False, processes: int | None = None) -> TrainBenchmark:
    """Benchmark the training config at `config` (a `wlm train` YAML/JSON) with `n_threads`
    physics threads and the update on as many (None: every core, whatever the config says: a
    recipe pinned to one thread to share the machine would otherwise time one core; the
    collect's inference keeps one torch thread, the trainer's default), from the actor at
    `init_from` (None: the config's `run.init_from`), in `processes` data-parallel processes
    (None: the config's `run.processes`; at most one a core); `bound` also times it on one core
    (module docstring)."""
    base = TrainConfig.from_dict(read_config_file(config))
    init_from = init_from or base.run.init_from
    threads = n_threads or os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        trainers = [Trainer(_timed_config(base, threads, n_envs, init_from, processes),
                            Path(tmp) / "bench", progress=False)]
        try:
            if bound:  # one process on one core
                trainers.append(Trainer(_timed_config(base, 1, n_envs, init_from, processes=1),
                                        Path(tmp) / "single_core", progress=False))
            return _measure(*trainers, name=str(config), init_from=init_from, repeats=repeats,
                            warmup=warmup, threads=threads)
        finally:
            for trainer in trainers:
                trainer.close()


def _timed_config(cfg: TrainConfig, threads: int, n_envs: int | None,
                  init_from: str | Path | None, processes: int | None = None) -> TrainConfig:
    """The config timed on `threads` cores in all: each of its processes (`processes`, None:
    the config's, at most one a core) gets its share of them."""
    processes = min(processes or cfg.run.processes, threads)
    per_process = max(1, threads // processes)
    run_changes = {"init_from": str(init_from) if init_from else None, "iterations": 10**9,
                   "torch_threads": 1, "update_threads": per_process, "processes": processes}
    env_changes = {"n_threads": per_process, **({"n_envs": n_envs} if n_envs else {})}
    cfg = cfg.replace(run=run_changes, env=env_changes)
    if cfg.ppo.freeze_actor_iterations:  # an update of the whole learner, as in steady state
        cfg = replace(cfg, ppo=replace(cfg.ppo, freeze_actor_iterations=0))
    return cfg


def _start_control_log(trainer: Trainer) -> None:
    trainer.env.env.world.start_control_log()


_VARIATIONS = ("friction", "payload", "mass_scale", "own_model")


def _stop_control_log(trainer: Trainer) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """This rank's logged start state and controls, and its worlds' model variations."""
    world = trainer.env.env.world
    start, controls = world.stop_control_log()
    snapshot = world.state_dict()
    return start, controls, {k: snapshot[k] for k in _VARIATIONS}


class _ReplayWorlds:
    """The worlds of every rank of a data-parallel run in one world of the whole batch on all
    the run's threads: the raw replay of their steps is one `mujoco.rollout` call, as for a
    one-process run."""

    def __init__(self, trainer: Trainer, threads: int):
        self._own = trainer.ranks.parallel  # one process replays on its own training world
        self.world = (make_world(SimConfig(n_envs=trainer.cfg.env.n_envs, n_threads=threads))
                      if self._own else trainer.env.env.world)

    def seconds(self, logs: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]]
                ) -> float:
        if len(logs) > 1:
            variations = {k: np.concatenate([log[2][k] for log in logs]) for k in _VARIATIONS}
            varied = np.flatnonzero(variations["own_model"])
            if varied.size:
                self.world.set_friction(variations["friction"][varied], varied)
                self.world.set_payload(variations["payload"][varied], varied)
                self.world.set_mass_scale(variations["mass_scale"][varied], varied)
        start = np.concatenate([log[0] for log in logs])
        controls = np.concatenate([log[1] for log in logs])
        return replay_seconds(self.world, start, controls)

    def close(self) -> None:
        if self._own:
            self.world.close()


def _measure(trainer: Trainer, single_core: Trainer | None = None, *, name: str,
             init_from: str | Path | None, repeats: int, warmup: int,
             threads: int | None = None) -> TrainBenchmark:
    env, alg = trainer.env, trainer.alg
    world = env.env.world
    threads = threads or world.n_threads
    steps = trainer.cfg.env.n_envs * alg.cfg.num_steps_per_env  # every rank's
    replay = _ReplayWorlds(trainer, threads)
    rows, single = [], []
    for r in range(warmup + repeats):
        trainer.on_every_rank(_start_control_log)
        phys0, sim0 = world.physics_seconds, env.sim_seconds
        stats = trainer.iteration()
        collect, update = stats["perf/collect_s"], stats["perf/update_s"]
        raw = replay.seconds(trainer.on_every_rank(_stop_control_log))
        if single_core is not None:  # right after, so that machine drift hits both alike
            one = single_core.iteration()
            one_s = one["perf/collect_s"] + one["perf/update_s"]
        if r < warmup:
            continue
        if single_core is not None:
            single.append({"iteration_s": one_s, "bound": threads * raw / one_s})
        physics = world.physics_seconds - phys0
        env_s = env.sim_seconds - sim0
        total = collect + update
        rows.append({"train": steps / total, "raw": steps / raw, "ratio": raw / total,
                     "iteration_s": total, "physics": physics / total,
                     "env_python": (env_s - physics) / total,
                     "inference": (collect - env_s) / total, "update": update / total})
    replay.close()
    med = {k: float(np.median([row[k] for row in rows])) for k in rows[0]}
    return TrainBenchmark(
        config=name, init_from=str(init_from) if init_from else None,
        n_envs=trainer.cfg.env.n_envs, steps_per_env=alg.cfg.num_steps_per_env,
        processes=trainer.ranks.size, n_threads=threads, repeats=repeats, train_env_steps_per_s=med["train"],
        raw_env_steps_per_s=med["raw"], ratio=med["ratio"],
        ratio_min=float(min(row["ratio"] for row in rows)),
        ratio_max=float(max(row["ratio"] for row in rows)),
        split={k: med[k] for k in ("physics", "env_python", "inference", "update")},
        iteration_s=med["iteration_s"],
        single_core_iteration_s=(float(np.median([s["iteration_s"] for s in single]))
                                 if single else None),
        ratio_bound=float(np.median([s["bound"] for s in single])) if single else None)
