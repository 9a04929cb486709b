"""`wlm eval`: the paper's simulation test for one controller, its figures as a table or JSON."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from sim import SimConfig, make_world
from sim.disturbances import NOMINAL, Disturbance
from sim.metrics import MetricsConfig, per_episode, summarize
from sim.protocol import ProtocolConfig, run_protocol

CONTROLLERS = ("wbc", "policy", "hybrid")


def build_controller(name: str, n_envs: int, checkpoint: Path | None = None):
    """A sim.protocol.Controller of the named kind for a batch of n_envs worlds."""
    if name == "wbc":
        from wbc.batched import BatchedWbc

        return BatchedWbc(n_envs)
    if name == "policy":
        from learning.policy import PolicyController, default_checkpoint

        return PolicyController.load(checkpoint or default_checkpoint())
    if name == "hybrid":
        from hybrid.supervisor import build_hybrid

        return build_hybrid(n_envs, checkpoint)
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")


def evaluate(controller: str = "wbc", repetitions: int = 4, steps: int = 500, seed: int = 0,
             checkpoint: Path | None = None, progress: bool = True, n_threads: int | None = None,
             protocol: ProtocolConfig | None = None,
             disturbance: Disturbance = NOMINAL) -> tuple[dict, dict]:
    """(summary figures, per-episode columns) of the protocol run for the named controller."""
    cfg = replace(protocol or ProtocolConfig(), repetitions=repetitions, steps=steps, seed=seed)
    with make_world(SimConfig(n_envs=cfg.n_envs, seed=seed, n_threads=n_threads)) as world:
        ctrl = build_controller(controller, world.n_envs, checkpoint)
        trace = run_protocol(world, ctrl, cfg, progress=progress, disturbance=disturbance)
    metrics = MetricsConfig()
    summary = {"controller": controller, "disturbance": disturbance.name,
               **summarize(trace, cfg=metrics)}
    return summary, per_episode(trace, cfg=metrics)


def format_summary(summary: dict) -> str:
    width = max(len(k) for k in summary)
    lines = []
    for key, value in summary.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"{key:<{width}}  {text}")
    return "\n".join(lines)
