"""Data-parallel training: P processes, each stepping n_envs / P worlds, one learner between them.

Why. One process leaves a core idle whenever Python runs (the env's observation, rewards and
randomisation, the actor's inference, the minibatch bookkeeping): MuJoCo's rollout threads
share the physics, nothing shares the rest. P processes with one core each run all of it side
by side. Measured on the 2-core machine (the shipped finetune, 1024 worlds x 48 steps): one
process with two threads 3.2-3.8 s per iteration, two processes of 512 worlds 2.7-3.0 s
(docs/design.md, "Two data-parallel processes").

How the processes stay one learner. Every rank holds the same networks and optimiser state and
draws its own episodes (its env seeded apart). They stay identical because every step that
changes them sees the same numbers on every rank:
- each minibatch gradient is the mean of the ranks' gradients (equal minibatch sizes: the
  gradient of their union) before clipping and the optimiser step;
- whole-batch statistics (advantage moments, the constraint terms, the value-bias start, the
  normaliser's moments) are reduced over every rank's rollout;
- the minibatch KL that drives the learning-rate schedule, and the iteration's stats that drive
  the curricula, are averaged over the ranks.

Rank 0 owns the run folder (config, metrics, TensorBoard, checkpoints, export). The other ranks
hold no file of their own: they run what rank 0 tells them (`Followers` here, their main loop in
`learning.trainer`) and hand their episodes in flight and generators to rank 0's checkpoint, so
a resumed run continues every rank's episodes exactly.

The processes meet through a file in a temporary folder (torch.distributed's file rendezvous)
and talk over gloo on the loopback interface only.

`Ranks()` (size 1) is what a single process uses: every reduction is the identity and touches
no torch.distributed, so a one-process run computes exactly what it would without this module.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
from torch import nn

# how far apart the ranks' env seeds lie (rank r draws from run.seed + r * RANK_SEED_STRIDE)
RANK_SEED_STRIDE = 100_003
# a collective that waits longer than this means a rank died without closing its socket
COLLECTIVE_TIMEOUT = datetime.timedelta(minutes=10)
LOOPBACK_INTERFACE = "lo"


class Ranks:
    """The processes of one training run and the reductions the learner needs across them.

    rank: this process's index (0 owns the run folder); size: how many processes. With size 1
    every method returns its input (or the single-process result) untouched.
    """

    def __init__(self, rank: int = 0, size: int = 1):
        if not 0 <= rank < size:
            raise ValueError(f"rank {rank} outside a group of {size}")
        self.rank, self.size = rank, size

    @classmethod
    def join(cls, rank: int, size: int, rendezvous: str | os.PathLike) -> Ranks:
        """Join (and, for the last to arrive, complete) the group meeting at the file
        `rendezvous`; gloo binds the loopback interface only."""
        import torch.distributed as dist

        os.environ.setdefault("GLOO_SOCKET_IFNAME", LOOPBACK_INTERFACE)
        dist.init_process_group("gloo", init_method=Path(rendezvous).absolute().as_uri(),
                                rank=rank, world_size=size, timeout=COLLECTIVE_TIMEOUT)
        return cls(rank, size)

    @property
    def parallel(self) -> bool:
        return self.size > 1

    @property
    def leader(self) -> bool:
        """Whether this process owns the run folder."""
        return self.rank == 0

    # ---- reductions -------------------------------------------------------------------------
    def sum_(self, x: torch.Tensor) -> torch.Tensor:
        """x summed over the ranks, in place."""
        if self.parallel:
            import torch.distributed as dist

            dist.all_reduce(x, op=dist.ReduceOp.SUM)
        return x

    def mean_(self, x: torch.Tensor) -> torch.Tensor:
        """x averaged over the ranks, in place."""
        if self.parallel:
            self.sum_(x).div_(self.size)
        return x

    def mean_float(self, x: float) -> float:
        if not self.parallel:
            return x
        return float(self.mean_(torch.tensor([x], dtype=torch.float64))[0])

    def mean(self, x: torch.Tensor, dim: int | None = None) -> torch.Tensor:
        """The mean of x over every rank's rows (all ranks hold the same number of rows)."""
        m = x.mean() if dim is None else x.mean(dim)
        return self.mean_(m)  # a fresh tensor: reduced in place

    def mean_std(self, x: torch.Tensor, dim: int | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and unbiased standard deviation of x over every rank's rows, as
        `x.mean(dim)`, `x.std(dim)` would give on the rows of all ranks together."""
        if not self.parallel:
            return (x.mean(), x.std()) if dim is None else (x.mean(dim), x.std(dim))
        n = x.numel() if dim is None else x.shape[dim]
        mean = self.mean(x, dim)
        dev = (x - mean).square()
        m2 = self.sum_(dev.sum() if dim is None else dev.sum(dim))
        return mean, torch.sqrt(m2 / (n * self.size - 1))

    def average_gradients(self, parameters: Iterable[nn.Parameter]) -> None:
        """Replace every gradient by its mean over the ranks (one collective for all)."""
        if not self.parallel:
            return
        grads = [p.grad for p in parameters if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        self.mean_(flat)
        at = 0
        for g in grads:
            g.copy_(flat[at:at + g.numel()].view_as(g))
            at += g.numel()

    def broadcast_module(self, module: nn.Module) -> None:
        """Every rank's parameters and buffers set to rank 0's."""
        if not self.parallel:
            return
        import torch.distributed as dist

        with torch.no_grad():
            for t in list(module.parameters()) + list(module.buffers()):
                dist.broadcast(t.data, src=0)

    def merge_stats(self, stats: dict[str, float], local: tuple[str, ...] = ("perf/",)
                    ) -> dict[str, float]:
        """The iteration's stats averaged over the ranks that logged each key; keys starting
        with a prefix in `local` (wall-clock timings) keep this rank's value. Episode means
        are weighted by each rank's count of finished episodes (`episode/count`)."""
        if not self.parallel:
            return stats
        every = self.all_gather(stats)
        out: dict[str, float] = {}
        for key in sorted(set().union(*every)):
            if key.startswith(local):
                if key in stats:
                    out[key] = stats[key]
                continue
            have = [s for s in every if key in s]
            if key.startswith("episode/") and key != "episode/count":
                weights = [s.get("episode/count", 1.0) for s in have]
                out[key] = sum(w * s[key] for w, s in zip(weights, have)) / sum(weights)
            elif key == "episode/count":
                out[key] = float(sum(s[key] for s in have))
            else:
                out[key] = sum(s[key] for s in have) / len(have)
        return out

    # ---- objects ----------------------------------------------------------------------------
    def all_gather(self, obj: Any) -> list[Any]:
        if not self.parallel:
            return [obj]
        import torch.distributed as dist

        out: list[Any] = [None] * self.size
        dist.all_gather_object(out, obj)
        return out

    def gather(self, obj: Any) -> list[Any] | None:
        """Every rank's `obj` at rank 0 (in rank order); None on the others."""
        if not self.parallel:
            return [obj]
        import torch.distributed as dist

        out: list[Any] | None = [None] * self.size if self.leader else None
        dist.gather_object(obj, out, dst=0)
        return out

    def broadcast(self, obj: Any = None) -> Any:
        """Rank 0's `obj` on every rank."""
        if not self.parallel:
            return obj
        import torch.distributed as dist

        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def close(self) -> None:
        if self.parallel:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()


class Followers:
    """Rank 0's handle on the other ranks: starts their processes, tells them what to run next,
    reports how one failed, stops them.

    `target(index, size, rendezvous, *args)` is the follower's main (a module-level function:
    the processes are spawned, not forked, so that no MuJoCo or torch thread state is copied);
    follower `index` is rank index + 1.
    """

    def __init__(self, target, args: tuple, size: int):
        import tempfile

        import torch.multiprocessing as mp

        if size < 2:
            raise ValueError("followers need a group of at least 2 processes")
        import multiprocessing

        if multiprocessing.current_process().daemon:
            raise RuntimeError(f"run.processes {size} starts processes, which this daemonic "
                               "worker process may not: set run.processes to 1 for runs "
                               "inside a worker pool")
        self._tmp = tempfile.TemporaryDirectory(prefix="wlm_ranks_")
        rendezvous = Path(self._tmp.name) / "rendezvous"
        # daemonic: a leader that exits without `stop` takes its followers with it instead of
        # waiting for them at exit while they wait for its next command
        self._context = mp.start_processes(target, args=(size, str(rendezvous), *args),
                                           nprocs=size - 1, join=False, daemon=True,
                                           start_method="spawn")
        self.ranks = Ranks.join(0, size, rendezvous)
        self._stopped = False

    def tell(self, *command: Any) -> None:
        """Send every follower its next command (a tuple the follower's main dispatches)."""
        self.ranks.broadcast(command)

    def failure(self, timeout: float = 10.0) -> str | None:
        """The error a follower died of (its traceback), or None while all live or ended well."""
        import torch.multiprocessing as mp

        try:
            self._context.join(timeout=timeout)
        except (mp.ProcessRaisedException, mp.ProcessExitedException) as exc:
            return str(exc)
        return None

    def stop(self, graceful: bool = True, timeout: float = 60.0) -> None:
        """Tell the followers to stop and wait for them (graceful), or end their processes
        (after a failure, when they may sit in a collective that will never complete)."""
        if self._stopped:
            return
        self._stopped = True
        try:
            if graceful:
                self.tell("stop")
                self.failure(timeout)
        except Exception:  # a follower already gone: end the rest below
            pass
        finally:
            for p in self._context.processes:
                if p.is_alive():
                    p.terminate()
                    p.join(5.0)
            self.ranks.close()
            self._tmp.cleanup()
