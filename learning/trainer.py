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
import random
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wlm.sim.layout import ACTION_NAMES, OBS_DIM, ACTION_DIM, OBS_FIELDS

from .action_scaling import ActionScaling
from .atomic_files import atomic_write_text
from .checkpoint import (CheckpointMismatchError, CheckpointReadError, checkpoint_problems,
                         export_policy, load_checkpoint, rank_state, read_checkpoint,
                         save_checkpoint)
from .config import (ConfigError, FromDict, from_dict, jsonable, require_non_negative,
                     require_positive, to_dict)
from .curriculum import KernelSharpening, LevelCurriculum
from .data_parallel import RANK_SEED_STRIDE, Followers, Ranks
from .env import EnvConfig, LocoManipEnv
from .networks import ActorCritic, NetworkConfig, default_network
from .p3o import ACPPO, P3OConfig, make_acppo
from .ppo import PPOConfig
from .rewards import COST_NAMES
from .runner import RolloutRunner

ALGOS = ("acppo", "ppo")


class TrainingDiverged(RuntimeError):
    """NaN/inf in observations, rewards, costs, losses or weights; the run stopped."""


@dataclass(frozen=True)
class RunConfig:
    """Run-level settings.

    algo: "acppo" (reward critic + constraint critic + P3O penalty) or "ppo" (no constraint
        critic, no penalty; costs are still logged).
    init_from: a behaviour-cloning (or any) checkpoint whose actor and normaliser start the run.
    init_std: the actor std after `init_from`, in normalised action units (x 10 Nm for the six
        torques, rad for the six arm targets); a float or 12 values. None keeps the checkpoint's.
    checkpoint_every: iterations between checkpoints (episodes run on across them).
    torch_threads: torch's intra-op threads. 1 by default: the networks are small and MuJoCo's
        rollout threads hold the cores while torch waits; with 2 torch threads on this 2-core
        machine one iteration of 64 worlds ran 3-15x slower (measured: 4.5k vs 0.2-2.4k
        env-steps/s). None leaves torch's setting alone.
    update_threads: torch's intra-op threads during the update, when the physics threads are
        idle (0: every core; None: as torch_threads).
    processes: data-parallel processes (learning.data_parallel): each steps env.n_envs /
        processes worlds and runs its own share of the collect and the update, the gradients
        averaged between them. The thread counts above and env.n_threads are per process (0 or
        None: the machine's cores shared among the processes). On 2 cores, 2 processes of one
        thread each run an iteration of the shipped finetune in 2.7-3.0 s against 3.2-3.8 s for
        one process of two threads (docs/design.md).
    """

    algo: str = "acppo"
    iterations: int = 100
    seed: int = 0
    checkpoint_every: int = 10
    keep_checkpoints: int = 3
    init_from: str | None = None
    init_std: float | tuple[float, ...] | None = 0.05
    torch_threads: int | None = 1
    update_threads: int | None = 0
    processes: int = 1

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(f"run.algo must be one of {ALGOS}, got {self.algo!r}")
        if self.iterations < 0 or self.checkpoint_every < 1 or self.keep_checkpoints < 1:
            raise ConfigError("need run.iterations >= 0, checkpoint_every >= 1, "
                              "keep_checkpoints >= 1")
        require_non_negative(self, "seed")
        require_positive(self, "init_std", "torch_threads", "processes")
        require_non_negative(self, "update_threads")


@dataclass(frozen=True)
class TrainConfig(FromDict):
    run: RunConfig = field(default_factory=RunConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    network: NetworkConfig = field(default_factory=default_network)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    p3o: P3OConfig = field(default_factory=P3OConfig)

    def __post_init__(self) -> None:
        if self.env.n_envs % self.run.processes:
            raise ConfigError(f"env.n_envs {self.env.n_envs} does not split evenly over "
                              f"run.processes {self.run.processes}: make it a multiple")

    def to_dict(self) -> dict[str, Any]:
        return jsonable(to_dict(self))

    def replace(self, **sections: dict[str, Any]) -> TrainConfig:
        """A copy with fields of the named sections replaced, e.g. replace(run={"seed": 1})."""
        merged = {}
        for name, changes in sections.items():
            if not changes:
                continue
            current = getattr(self, name)
            unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(current)})
            if unknown:
                raise ConfigError(f"{name}: unknown key(s) {unknown}")
            merged[name] = from_dict(type(current), {**_shallow(current), **changes})
        return dataclasses.replace(self, **merged)  # checked as a whole (e.g. worlds / processes)


def _shallow(cfg) -> dict[str, Any]:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def finetune_config(**run: Any) -> TrainConfig:
    """The settings chosen for finetuning a cloned actor on 2 CPU cores (see module doc).

    - std: init 0.05, capped at 0.1 (normalised units: 0.5 Nm / 1 Nm on the torques, 0.05 / 0.1
      rad on the arm targets); the cloned actor keeps balancing under that noise, while at 0.3
      it falls often (measured; the note gives the figures).
    - 10 critic-only iterations first (actor frozen), so the first policy gradients use
      advantages from critics that fit the cloned actor's returns instead of random ones.
    - frozen normaliser, fixed small learning rate for the actor (adaptive KL schedule with a
      low ceiling), short 24-step rollouts on 64 worlds.
    - the curriculum starts at its narrow default and widens on success.
    """
    net = dataclasses.replace(default_network(), init_std=0.05, max_std=0.1)
    ppo = PPOConfig(num_steps_per_env=24, num_learning_epochs=4, num_mini_batches=4,
                    learning_rate=3e-4, max_learning_rate=1e-3, desired_kl=0.005,
                    entropy_coef=0.0, freeze_actor_iterations=10, update_normalizer=False)
    return TrainConfig(run=RunConfig(**run), env=EnvConfig(n_envs=64), network=net, ppo=ppo)


# ---- env wrapper: timing, finite checks, per-cost logging --------------------------------------
class GuardedEnv:
    """Wraps `LocoManipEnv`: times `step` (the simulation share), raises `TrainingDiverged` on a
    non-finite observation/reward/cost, and logs each cost as info["cost/<name>"]."""

    def __init__(self, env: LocoManipEnv):
        self.env = env
        self.num_envs = env.num_envs
        self.single_action_space = env.single_action_space
        self.sim_seconds = 0.0
        self.steps = 0
        self.iteration = 0

    def reset(self, **kw):
        t0 = time.perf_counter()
        out = self.env.reset(**kw)
        self.sim_seconds += time.perf_counter() - t0
        self._check(out[0], None, None, "reset")
        return out

    def step(self, actions):
        t0 = time.perf_counter()
        obs, rew, term, trunc, info = self.env.step(actions)
        self.sim_seconds += time.perf_counter() - t0
        self.steps += self.num_envs
        costs = info["costs"]
        self._check(obs, rew, costs, "step")
        for k, name in enumerate(self.env.cost_names):
            info[f"cost/{name}"] = costs[:, k]
        return obs, rew, term, trunc, info

    def _check(self, obs, rew, costs, where: str) -> None:
        for what, arr in (("observation", obs), ("reward", rew), ("cost", costs)):
            if arr is None:
                continue
            bad = ~np.isfinite(np.asarray(arr))
            if bad.any():
                envs = sorted(set(np.nonzero(bad)[0].tolist()))[:8]
                detail = ""
                if what == "observation":
                    cols = sorted(set(np.nonzero(bad)[1].tolist()))
                    names, start = [], 0
                    for f in OBS_FIELDS:
                        if any(start <= c < start + f.size for c in cols):
                            names.append(f.name)
                        start += f.size
                    detail = f" in fields {names}"
                raise TrainingDiverged(f"non-finite {what} from env {where} at iteration "
                                       f"{self.iteration + 1}, env(s) {envs}{detail}")

    def close(self):
        self.env.close()


# ---- initialising from a cloned actor ------------------------------------------------------------
def init_actor_from(model: ActorCritic, path: str | Path,
                    init_std: float | tuple[float, ...] | None = None,
                    scaling: ActionScaling | None = None) -> dict[str, Any]:
    """Copy the actor (mean network and std) and the observation normaliser from a checkpoint.

    Checks the robot spec and dims, and (given `scaling`) that the actor's outputs meant the same
    physical actions; a different actor architecture is a clear error. Returns the checkpoint's
    configs.
    """
    blob = read_checkpoint(path)
    problems = []
    theirs = ActionScaling.from_saved((blob.get("configs") or {}).get("action"))
    if scaling is not None and theirs != scaling:
        problems.append(f"action scaling {theirs} (checkpoint) != {scaling} (this run's "
                        "env.action): set env.action to the checkpoint's")
    problems += checkpoint_problems(blob, obs_dim=model.obs_dim, action_dim=model.action_dim)
    if problems:
        raise CheckpointMismatchError(f"{path}: cannot initialise from it: " + "; ".join(problems))
    state = blob["algorithm"]["model"]
    take = {k: v for k, v in state.items()
            if k.startswith(("normalizer.", "actor.")) and not k.startswith("actor.log_std_m")}
    own = model.state_dict()
    wrong = [f"{k}: {tuple(v.shape)} (checkpoint) vs {tuple(own[k].shape)} (model)"
             for k, v in take.items() if k in own and own[k].shape != v.shape]
    missing = [k for k in own if k.startswith("actor.mean_net") and k not in take]
    if wrong or missing:
        theirs = (blob.get("configs") or {}).get("network", {}).get("actor_hidden")
        raise CheckpointMismatchError(
            f"{path}: actor architecture differs (checkpoint actor_hidden={theirs}, model "
            f"actor_hidden={model.config.actor_hidden}): {'; '.join(wrong or missing)[:300]}")
    model.load_state_dict(take, strict=False)
    if init_std is not None:
        std = torch.as_tensor(init_std, dtype=torch.float32).expand(model.action_dim)
        with torch.no_grad():
            model.actor.log_std.copy_(std.log())
    model.actor.clamp_std_()
    return blob.get("configs") or {}


# ---- the trainer -------------------------------------------------------------------------------
def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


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
        elif cfg is None:
            raise ValueError("a TrainConfig is needed for a new run")
        elif self.ckpt_dir.is_dir() and any(self.ckpt_dir.glob("it_*.pt")):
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
