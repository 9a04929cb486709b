"""`wlm train`: AC-PPO (or plain PPO) on `LocoManipEnv` with a run folder you can trust.

Run folder `runs/<name>/`:
    config.json             the full resolved `TrainConfig` (a resume reads it back)
    checkpoints/it_<k>.pt   atomic checkpoints every `checkpoint_every` iterations (last few kept)
    tb/                     TensorBoard events: every reward term (reward/<name>), every cost
                            (cost/<name>), constraint terms, curriculum level and std, action std
                            (per entry), value losses, env-steps/s, sim vs learning time share
    metrics.jsonl           the same per-iteration stats as JSON lines
    policy.ts               TorchScript export of the final deterministic actor
    final.pt                the final checkpoint (same format as the others)

Determinism and `--resume`. Runs are seeded (torch, numpy, python, the env's and the world's
generators). A checkpoint holds every generator's state, the curricula, the optimiser and
learning rate, and a snapshot of the episodes in flight (every world's physics state, episode
counters, reward memory, randomisation draws and latency buffers, the runner's last observation
and running returns); so a run resumed from iteration k continues bit-for-bit as the
uninterrupted run would have, and checkpointing itself changes nothing (both tested). Episodes
are never cut at a checkpoint.

Faults. A non-finite observation, reward or cost from the env, or a non-finite loss or weight
after an update, stops the run with `TrainingDiverged` naming what and when; nothing is saved
after the fault, so the last checkpoint on disk is the last good state.

Finetuning a cloned actor (`init_from`): the actor's weights *and its observation normaliser*
come from the behaviour-cloning checkpoint (critics start fresh); `ppo.update_normalizer` should
stay False so that the actor keeps seeing the input statistics it was cloned under; the actor is
frozen for `ppo.freeze_actor_iterations` updates while the critics fit its returns; and its std is
set to `init_std` (normalised action units) with `network.max_std` capping it (see
`finetune_config`).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wlm.sim.layout import ACTION_DIM, ACTION_NAMES, OBS_DIM

from .actor_init import init_actor_from
from .atomic_files import atomic_write_text
from .checkpoint import (CheckpointMismatchError, CheckpointReadError, export_policy,
                         load_checkpoint, rank_state, save_checkpoint)
from .config import to_dict
from .curriculum import KernelSharpening, LevelCurriculum
from .data_parallel import RANK_SEED_STRIDE, Followers, Ranks
from .env import LocoManipEnv
from .guarded_env import GuardedEnv, TrainingDiverged
from .p3o import ACPPO, make_acppo
from .rewards import COST_NAMES
from .runner import RolloutRunner
from .seeding import seed_everything
from .train_config import TrainConfig


def _finite_stats(stats: dict[str, float]) -> list[str]:
    return [k for k, v in stats.items() if isinstance(v, float) and not math.isfinite(v)]


class Trainer:
    """Builds env + learner from a `TrainConfig`, runs it in `run_dir`, resumes from it.

    With `run.processes` P > 1 the run is data-parallel (learning.data_parallel): this process
    is rank 0 and owns the run folder; it starts P - 1 follower processes, each stepping its own
    n_envs / P worlds, and every call here (`iteration`, `save`, `on_every_rank`) runs on all of
    them.
    """

    def __init__(self, cfg: TrainConfig | None, run_dir: str | Path, resume: bool = False,
                 progress: bool = True, echo: Callable[[str], None] = print,
                 iterations: int | None = None, ranks: Ranks | None = None):
        """cfg: the run's config (ignored on resume, where the run folder's config.json is
        read back). iterations: override of run.iterations (e.g. to extend a resumed run).
        ranks: given only to a follower of a data-parallel run (`_follower_main`)."""
        self.run_dir = Path(run_dir)
        self.echo, self.progress = echo, progress
        self.ckpt_dir = self.run_dir / "checkpoints"
        self._followers: Followers | None = None
        self._failed = False
        follower = ranks is not None and not ranks.leader
        if follower:
            resume = False  # rank 0 tells it what to load (`_sync_followers`)
        elif resume:
            saved = self.run_dir / "config.json"
            if not saved.is_file():
                raise FileNotFoundError(f"--resume: no run at {self.run_dir} (config.json missing)")
            cfg = TrainConfig.from_dict(json.loads(saved.read_text()))
            if not self.checkpoints():
                # stopped before its first checkpoint: nothing to continue but its config
                self.echo(f"--resume: {self.run_dir} was stopped before its first checkpoint; "
                          "starting it over from its saved config")
                resume = False
        elif cfg is None:
            raise ValueError("a TrainConfig is needed for a new run")
        elif self.checkpoints():
            raise FileExistsError(f"{self.run_dir} already holds checkpoints: pass --resume to "
                                  "continue it or choose another --name")
        if iterations is not None:  # only the iteration budget may change on resume
            cfg = cfg.replace(run={"iterations": iterations})
        self.cfg = cfg
        if ranks is None and cfg.run.processes > 1:
            self._followers = Followers(_follower_main, (cfg.to_dict(), str(self.run_dir)),
                                        cfg.run.processes)
            ranks = self._followers.ranks
        self.ranks = ranks or Ranks()
        try:
            with self._ranks_failing():  # a follower that failed to build names why
                self._build_and_start(cfg, follower, resume)
        except BaseException:
            self.close()
            raise

    def _build_and_start(self, cfg: TrainConfig, follower: bool, resume: bool) -> None:
        """This rank's share of the run; on rank 0 also the run folder (fresh or resumed) and
        the followers' start from it."""
        self._build(cfg)
        if follower:
            return
        self.history: list[dict[str, float]] = []
        self.last_checkpoint: Path | None = None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if resume:
            path = self._resume()
        else:
            path = None
            if cfg.run.init_from:
                init_actor_from(self.alg.model, cfg.run.init_from, cfg.run.init_std,
                                cfg.env.action)
                # the optimiser's lr state is fresh; Adam moments start at zero either way
            (self.run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
            self._cut_metrics(0)  # lines of a run killed before its first checkpoint
        self._sync_followers(path)

    def _build(self, cfg: TrainConfig) -> None:
        """This rank's env (its share of the worlds, its own seeds) and the learner."""
        rank, size = self.ranks.rank, self.ranks.size
        if cfg.run.torch_threads:
            torch.set_num_threads(cfg.run.torch_threads)
        seed_everything(cfg.run.seed)  # the same initial networks on every rank
        env_cfg = dataclasses.replace(
            cfg.env, seed=cfg.run.seed + RANK_SEED_STRIDE * rank, n_envs=cfg.env.n_envs // size,
            n_threads=cfg.env.n_threads or (self._cores() if size > 1 else None))
        self.env = GuardedEnv(LocoManipEnv(env_cfg))
        p3o = dataclasses.replace(cfg.p3o, use_constraint_critic=cfg.run.algo == "acppo")
        self.alg: ACPPO = make_acppo(OBS_DIM, ACTION_DIM, self.env.num_envs, cfg.network,
                                     cfg.ppo, p3o, ranks=self.ranks)
        if size > 1:  # each rank samples its own actions and minibatches
            seed_everything(cfg.run.seed + RANK_SEED_STRIDE * rank)
        self.curriculum = self.env.env.curriculum
        self.randomization_curriculum = (
            LevelCurriculum(cfg.env.randomization_curriculum)
            if cfg.env.randomization_curriculum.enabled and cfg.env.randomization.enabled else None)
        self.kernel_sharpening = (
            KernelSharpening.for_rewards(cfg.env.kernel_sharpening, self.env.env.rewards)
            if cfg.env.kernel_sharpening.enabled else None)
        self.runner = RolloutRunner(self.env, self.alg, curriculum=self.curriculum)
        self._writer = None
        self._apply_randomization_level()

    def _cores(self) -> int:
        """The cores of this process: the machine's, shared among the ranks."""
        return max(1, (os.cpu_count() or 1) // self.ranks.size)

    def _apply_randomization_level(self) -> None:
        if self.randomization_curriculum is not None:
            self.env.env.randomizer.level = self.randomization_curriculum.level

    def _resume(self) -> Path:
        """Restore the newest good checkpoint (rank 0); returns its path."""
        path, saved = self._load_latest_good()
        self._restore(saved)
        self.last_checkpoint = path
        self._cut_metrics(self.alg.iteration)
        self.echo(f"resumed {self.run_dir} at iteration {self.alg.iteration} from {path.name}")
        return path

    def _restore(self, saved: dict[str, Any]) -> None:
        if saved["env_state"] is not None:
            self.env.env.load_state_dict(saved["env_state"]["env"])
            self.runner.load_state_dict(saved["env_state"]["runner"])
        if self.randomization_curriculum is not None:
            self.randomization_curriculum.load_state_dict(
                saved["extra"]["randomization_curriculum"])
        self._apply_randomization_level()
        if self.kernel_sharpening is not None:
            state = saved["extra"].get("kernel_sharpening")
            if state is None:
                raise CheckpointMismatchError("the checkpoint holds no kernel_sharpening state "
                                              "(saved by a run without it)")
            self.kernel_sharpening.load_state_dict(state)
            self.kernel_sharpening.apply(self.env.env.rewards)

    def _sync_followers(self, checkpoint: Path | None) -> None:
        """Every follower loads its rank's share of `checkpoint` (a resume), then takes rank 0's
        networks (a fresh run: the cloned actor, the initial critics)."""
        self._tell("sync", None if checkpoint is None else str(checkpoint))
        self.ranks.broadcast_module(self.alg.model)

    def _follower_sync(self, checkpoint: str | None) -> None:
        if checkpoint is not None:
            saved = load_checkpoint(checkpoint, self.alg, curriculum=self.curriculum,
                                    generators=self._generators(), rank=self.ranks.rank)
            self._restore(saved)
        self.ranks.broadcast_module(self.alg.model)

    def _tell(self, *command: Any) -> None:
        """Rank 0 tells the followers to run `command` too (nothing in a one-process run)."""
        if self._followers is not None:
            self._followers.tell(*command)

    def on_every_rank(self, fn: Callable[[Trainer], Any]) -> list[Any]:
        """fn(trainer) on every rank's trainer; their results in rank order (one in a
        one-process run). fn must be a module-level function (the followers import it)."""
        with self._ranks_failing():
            self._tell("call", f"{fn.__module__}:{fn.__qualname__}")
            return self.ranks.gather(fn(self))

    @contextmanager
    def _ranks_failing(self):
        """Any exception marks the run failed (the followers may sit in a collective: `close`
        then ends them instead of telling them to stop); one caused by a follower that died is
        raised as what that follower died of."""
        try:
            yield
        except BaseException as exc:
            self._failed = True
            self._raise_follower_failure(exc)
            raise

    # ---- persistence ---------------------------------------------------------------------------
    def _generators(self) -> dict[str, np.random.Generator]:
        return {"env": self.env.env.rng, "world": self.env.env.world.rng}

    def checkpoints(self) -> list[Path]:
        return sorted(self.ckpt_dir.glob("it_*.pt"))

    def latest_checkpoint(self) -> Path | None:
        cks = self.checkpoints()
        return cks[-1] if cks else None

    def _load_latest_good(self) -> tuple[Path, dict[str, Any]]:
        """Restore the newest checkpoint that reads; one cut short by a kill (save_checkpoint
        writes atomically, so only a damaged disk or a foreign file gets here) is set aside as
        `<name>.corrupt` and the one before it is used."""
        cks = self.checkpoints()
        if not cks:
            raise FileNotFoundError(f"--resume: {self.ckpt_dir} holds no checkpoint")
        for path in reversed(cks):
            try:
                return path, load_checkpoint(path, self.alg, curriculum=self.curriculum,
                                             generators=self._generators())
            except CheckpointMismatchError as exc:
                if not isinstance(exc, CheckpointReadError):  # it reads, but is another run's
                    raise
                self.echo(f"--resume: {path.name} does not read ({exc}); trying the one before")
                path.rename(path.with_name(path.name + ".corrupt"))
            except Exception as exc:  # unreadable file: torch/zip/pickle errors of every kind
                self.echo(f"--resume: {path.name} does not read ({type(exc).__name__}); "
                          "trying the one before")
                path.rename(path.with_name(path.name + ".corrupt"))
        raise FileNotFoundError(f"--resume: no checkpoint in {self.ckpt_dir} reads")

    def _cut_metrics(self, iteration: int) -> None:
        """Drop metrics.jsonl lines after `iteration` (written after the checkpoint resumed
        from) and a last line cut short by a kill, so the resumed run appends without
        duplicates."""
        path = self.run_dir / "metrics.jsonl"
        if not path.is_file():
            return
        kept = []
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if row.get("iteration", 0) <= iteration:
                kept.append(line)
        atomic_write_text(path, "".join(f"{line}\n" for line in kept))

    def _env_state(self) -> dict[str, Any]:
        return {"env": self.env.env.state_dict(), "runner": self.runner.state_dict()}

    def _extra(self) -> dict[str, Any]:
        extra: dict[str, Any] = {"iteration": self.alg.iteration}
        if self.randomization_curriculum is not None:
            extra["randomization_curriculum"] = self.randomization_curriculum.state_dict()
        if self.kernel_sharpening is not None:
            extra["kernel_sharpening"] = self.kernel_sharpening.state_dict()
        return extra

    def save(self) -> Path | None:
        """Checkpoint every rank's state into one file (rank 0 writes it; None on the others)."""
        self._tell("save")
        shares = (self.ranks.gather(rank_state(self._generators(), self._env_state()))
                  if self.ranks.parallel else [None])
        if not self.ranks.leader:
            return None
        it = self.alg.iteration
        path = save_checkpoint(self.ckpt_dir / f"it_{it:06d}.pt", self.alg,
                               curriculum=self.curriculum, generators=self._generators(),
                               configs={**self.cfg.to_dict(), "action": to_dict(self.cfg.env.action)},
                               extra=self._extra(), env_state=self._env_state(),
                               rank_states=shares[1:])
        for old in self.checkpoints()[:-self.cfg.run.keep_checkpoints]:
            old.unlink()
        self.last_checkpoint = path
        return path

    def export(self) -> tuple[Path, Path]:
        final = save_checkpoint(self.run_dir / "final.pt", self.alg, curriculum=self.curriculum,
                                generators=self._generators(),
                                configs={**self.cfg.to_dict(),
                                         "action": to_dict(self.cfg.env.action)},
                                extra=self._extra())
        ts = export_policy(self.alg.model, self.run_dir / "policy.ts",
                           meta_extra={"action_scaling": to_dict(self.cfg.env.action),
                                       "action_units": "normalised"})
        return final, ts

    # ---- logging -------------------------------------------------------------------------------
    def writer(self):
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.run_dir / "tb"),
                                         purge_step=self.alg.iteration + 1)
        return self._writer

    def _log(self, it: int, stats: dict[str, float]) -> None:
        bad = _finite_stats(stats)
        params_ok = all(torch.isfinite(p).all() for p in self.alg.model.parameters())
        if bad or not params_ok:
            what = f"stats {bad[:6]}" if bad else "network weights"
            raise TrainingDiverged(f"non-finite {what} after update {it}")
        if not self.ranks.leader:
            return
        w = self.writer()
        for k, v in stats.items():
            w.add_scalar(k, v, it)
        with open(self.run_dir / "metrics.jsonl", "a") as f:
            f.write(json.dumps({"iteration": it, **stats}) + "\n")
        self.history.append({"iteration": it, **stats})

    # ---- main loop -----------------------------------------------------------------------------
    def run(self) -> list[dict[str, float]]:
        """Train to `run.iterations`, checkpointing every `checkpoint_every`; export at the end.

        Raises TrainingDiverged (after reporting the last good checkpoint) on a fault.
        """
        cfg = self.cfg.run
        t_start = time.perf_counter()
        try:
            with self._ranks_failing():
                while self.alg.iteration < cfg.iterations:
                    k = cfg.checkpoint_every - self.alg.iteration % cfg.checkpoint_every
                    for _ in range(min(k, cfg.iterations - self.alg.iteration)):
                        self.iteration()
                    self.save()
        except TrainingDiverged as exc:
            where = (f"last good checkpoint: {self.last_checkpoint} (kept)" if self.last_checkpoint
                     else "no checkpoint was written before the fault")
            raise TrainingDiverged(f"training stopped: {exc}; {where}") from exc
        finally:
            if self._writer is not None:
                self._writer.flush()
        final, ts = self.export()
        self.wall_seconds = time.perf_counter() - t_start
        return self.history

    @contextmanager
    def _learner_threads(self):
        """torch's threads for the learner's whole-batch work (the critics' pass over the
        rollout, the update), while the physics threads are idle."""
        threads = self.cfg.run.update_threads
        if threads is None or not self.cfg.run.torch_threads:
            yield
            return
        torch.set_num_threads(threads or self._cores())
        try:
            yield
        finally:
            torch.set_num_threads(self.cfg.run.torch_threads)

    def iteration(self) -> dict[str, float]:
        """One collect + update + curricula + logging; returns the logged stats."""
        self._tell("iteration")
        env, alg = self.env, self.alg
        env.iteration = alg.iteration
        sim0, steps0 = env.sim_seconds, env.steps
        stats = self.runner.iteration(learner_scope=self._learner_threads)  # and the curriculum
        if self.randomization_curriculum is not None:
            stats["randomization/raised"] = float(self.randomization_curriculum.update(stats))
            self.env.env.randomizer.level = self.randomization_curriculum.level
        if self.kernel_sharpening is not None:  # on every rank alike: the stats are merged
            stats["sharpening/sharpened"] = float(len(self.kernel_sharpening.update(stats)))
            self.kernel_sharpening.apply(self.env.env.rewards)
            stats.update(self.kernel_sharpening.log_dict())
        total = stats["perf/collect_s"] + stats["perf/update_s"]
        sim = env.sim_seconds - sim0
        std = alg.model.actor.std.detach()
        stats.update({
            "curriculum/level": float(self.curriculum.level),
            **{f"curriculum/std_{a}": float(s) for a, s in zip("xyz", self.curriculum.std)},
            **{f"policy/std/{n}": float(s) for n, s in zip(ACTION_NAMES, std)},
            "perf/env_steps_per_s": (env.steps - steps0) * self.ranks.size / total,  # all ranks
            "perf/sim_share": sim / total,
            "perf/learn_share": 1.0 - sim / total,
            "perf/iteration_s": total,
        })
        self._log(alg.iteration, stats)
        if self.progress:
            self.echo(self._line(stats))
        return stats

    def _line(self, s: dict[str, float]) -> str:
        it = self.alg.iteration
        parts = [f"it {it:5d}/{self.cfg.run.iterations}",
                 f"ret {s.get('episode/return', float('nan')):8.2f}",
                 f"len {s.get('episode/length', float('nan')):6.1f}",
                 f"rew {s.get('rollout/mean_step_reward', float('nan')):6.3f}",
                 f"vloss {s.get('loss/value', float('nan')):.3g}",
                 f"std {s['policy/std_mean']:.3f}", f"cur {int(s['curriculum/level'])}",
                 f"{s['perf/env_steps_per_s']:.0f} st/s sim {100 * s['perf/sim_share']:.0f}%"]
        if "sharpening/gripper_pos_tracking_k" in s:
            parts.append(f"k_pos {s['sharpening/gripper_pos_tracking_k']:.0f}")
        if "sharpening/gripper_rot_tracking_k" in s:
            parts.append(f"k_rot {s['sharpening/gripper_rot_tracking_k']:.0f}")
        for name in COST_NAMES:
            if f"cost/{name}" in s:
                parts.append(f"{name[:8]} {s[f'cost/{name}']:.3g}")
        return " | ".join(parts)

    def _raise_follower_failure(self, exc: BaseException) -> None:
        """A collective failed because a follower died: raise what it died of instead."""
        if self._followers is None or not isinstance(exc, Exception) or isinstance(
                exc, TrainingDiverged):
            return
        failure = self._followers.failure(timeout=10.0)
        if failure is None:
            return
        last = failure.strip().splitlines()[-1] if failure.strip() else failure
        kind = TrainingDiverged if "TrainingDiverged" in failure else RuntimeError
        raise kind(f"a data-parallel rank failed: {last}") from exc

    def close(self) -> None:
        if getattr(self, "_writer", None) is not None:
            self._writer.close()
        if getattr(self, "env", None) is not None:
            self.env.close()
        if self._followers is not None:
            self._followers.stop(graceful=not self._failed)
            self._followers = None


def _follower_main(index: int, size: int, rendezvous: str, cfg: dict[str, Any],
                   run_dir: str) -> None:
    """A follower rank of a data-parallel run: builds its share of the run, then runs what rank
    0 tells it until told to stop (`Trainer._tell`)."""
    ranks = Ranks.join(index + 1, size, rendezvous)
    trainer = Trainer(TrainConfig.from_dict(cfg), run_dir, progress=False, ranks=ranks)
    try:
        while True:
            command, *args = ranks.broadcast()
            if command == "stop":
                break
            if command == "iteration":
                trainer.iteration()
            elif command == "save":
                trainer.save()
            elif command == "sync":
                trainer._follower_sync(*args)
            elif command == "call":
                module, name = args[0].split(":")
                ranks.gather(getattr(importlib.import_module(module), name)(trainer))
            else:
                raise RuntimeError(f"follower rank {ranks.rank}: unknown command {command!r}")
    finally:
        trainer.close()
        ranks.close()
