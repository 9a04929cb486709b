"""`wlm eval`: the paper's simulation test for one controller, its figures as a table or JSON."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from wlm.hybrid import controllers
from wlm.sim import SimConfig, make_world
from wlm.sim.disturbances import NOMINAL, Disturbance
from wlm.sim.metrics import MetricsConfig, Scores, figures, score
from wlm.sim.protocol import ProtocolConfig, Trace, run_protocol

from .shards import Backend, open_store, run_shards, shard_seed, split

# the registry of hybrid.controllers, under the names this module has always offered
CONTROLLERS = controllers.CONTROLLERS
WBC_CONTROLLERS = controllers.expert_names()
build_controller = controllers.build_controller


@dataclass(frozen=True)
class ShardingConfig:
    """How a protocol run splits into shards: `episodes_per_shard` worlds per velocity case each
    (shard k seeded by experiments.shards.shard_seed), run on `backend`. A run of up to
    `episodes_per_shard` repetitions is one shard, i.e. exactly the unsharded run."""

    episodes_per_shard: int = 128
    backend: Backend = Backend()


def checkpoint_id(controller: str, checkpoint: Path | None) -> str | None:
    """What a shard's result depends on besides its config: the policy file's content."""
    if not controllers.controller_spec(controller).uses_policy:
        return None
    if checkpoint is None:
        from wlm.learning.policy import default_checkpoint

        checkpoint = default_checkpoint()
    data = Path(checkpoint).read_bytes()
    return f"{Path(checkpoint).name}:{hashlib.sha256(data).hexdigest()[:16]}"


def protocol_shards(cfg: ProtocolConfig, episodes_per_shard: int) -> list[ProtocolConfig]:
    """The protocol run `cfg` as shards of at most `episodes_per_shard` repetitions."""
    return [replace(cfg, repetitions=n, seed=shard_seed(cfg.seed, k))
            for k, n in enumerate(split(cfg.repetitions, episodes_per_shard))]


def run_scored(controller: str, checkpoint: Path | None, cfg: ProtocolConfig,
               disturbance: Disturbance = NOMINAL, n_threads: int | None = None,
               progress: bool = False, metrics: MetricsConfig = MetricsConfig(),
               extra: Callable[[Trace], dict] | None = None) -> tuple[Scores, Trace]:
    """One protocol run of the named controller: its scores (with `extra(trace)`'s per-step
    terms) and its trace."""
    with make_world(SimConfig(n_envs=cfg.n_envs, seed=cfg.seed, n_threads=n_threads)) as world:
        ctrl = build_controller(controller, world.n_envs, checkpoint)
        trace = run_protocol(world, ctrl, cfg, progress=progress, disturbance=disturbance)
    scores = score(trace, cfg=metrics)
    if extra is not None:
        scores.extra.update(extra(trace))
    return scores, trace


def shard_scores(controller, checkpoint, cfg, disturbance, n_threads, metrics):
    return run_scored(controller, checkpoint, cfg, disturbance, n_threads, metrics=metrics)[0]


def evaluate(controller: str = "wbc", repetitions: int = 4, steps: int = 500, seed: int = 0,
             checkpoint: Path | None = None, progress: bool = True, n_threads: int | None = None,
             protocol: ProtocolConfig | None = None, disturbance: Disturbance = NOMINAL,
             sharding: ShardingConfig = ShardingConfig(),
             parts: Path | None = None) -> tuple[dict, dict]:
    """(summary figures, per-episode columns) of the protocol run for the named controller.
    Runs of several shards keep each finished shard under `parts` (a rerun resumes there; none:
    a temporary folder)."""
    cfg = replace(protocol or ProtocolConfig(), repetitions=repetitions, steps=steps, seed=seed)
    metrics = MetricsConfig()
    shards = protocol_shards(cfg, sharding.episodes_per_shard)
    if len(shards) == 1 and sharding.backend.ray is None:
        scores = run_scored(controller, checkpoint, cfg, disturbance, n_threads, progress,
                            metrics)[0]
    else:
        job = {"controller": controller, "checkpoint": checkpoint_id(controller, checkpoint),
               "protocol": asdict(cfg),
               "disturbance": asdict(disturbance), "episodes_per_shard": sharding.episodes_per_shard}
        jobs = [(k, (controller, checkpoint, c, disturbance, 1, metrics))
                for k, c in enumerate(shards)]
        with open_store(parts, job) as store:
            scores = Scores.join(run_shards(shard_scores, jobs, store, sharding.backend,
                                            progress, desc=f"{controller} shards"))
    summary = {"controller": controller, "disturbance": disturbance.name, **figures(scores)}
    if cfg.orientations is not None:
        summary["gripper_orientations"] = asdict(cfg.orientations)
    return summary, scores.episodes


def format_summary(summary: dict) -> str:
    width = max(len(k) for k in summary)
    lines = []
    for key, value in summary.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"{key:<{width}}  {text}")
    return "\n".join(lines)
