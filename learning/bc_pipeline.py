"""The `wlm bc` pipeline: expert data -> cloned actor (+ DAgger) -> checkpoint and TorchScript.

Output folder (`runs/<name>/` by default):
    bc_config.json   the resolved `BCRunConfig`
    bc.pt            checkpoint (`learning.checkpoint` format; an `ActorCritic` with the three
                     constraint-critic heads, so `wlm train --init-from` takes it directly)
    policy.ts        TorchScript of the deterministic actor (raw obs -> normalised action)
    bc_metrics.json  held-out errors (physical units), DAgger rounds, wall-clock times
    tb/              TensorBoard: per-epoch train/held-out loss and errors, per-round DAgger stats

The expert comes in through `expert_factory(n_envs) -> sim.protocol.Controller`, so this module
never imports `wbc` (the CLI passes `wbc.batched.BatchedWbc`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim import SimConfig, make_world
from wlm.sim.layout import ACTION_DIM, OBS_DIM
from wlm.sim.randomization import RandomizationConfig

from .bc import (BCConfig, BehaviorCloning, DaggerConfig, RolloutConfig, SceneRollouts, Transitions,
                 collect, run_dagger, split_by_demo)
from .checkpoint import export_policy, save_checkpoint
from .config import FromDict, jsonable, to_dict
from .action_scaling import ActionScaling
from .networks import ActorCritic, NetworkConfig, default_network
from .rewards import COST_NAMES
from .seeding import seed_everything


@dataclass(frozen=True)
class BCRunConfig(FromDict):
    """Everything `wlm bc` does. `expert` is used only when no dataset file is given: that many
    expert-only rollout steps are flown with the expert to make the initial data.
    `expert_controller` names the expert for the caller's factory (`wlm bc`: "wbc" or a WBC
    preset such as "wbc_offset", the names of `wlm eval -c`)."""

    expert_controller: str = "wbc"
    bc: BCConfig = field(default_factory=BCConfig)
    dagger: DaggerConfig = field(default_factory=DaggerConfig)
    expert: RolloutConfig = field(default_factory=lambda: RolloutConfig(n_envs=32, steps=1000))
    network: NetworkConfig = field(default_factory=default_network)
    action: ActionScaling = field(default_factory=ActionScaling)


def load_dataset(path: str | Path) -> Transitions:
    """Expert transitions of an HDF5 file from `wlm generate` (robot spec checked)."""
    from .dataset import load_tensors

    return Transitions.from_tensors(load_tensors(path, DEFAULT_SPEC.hash())).finite()


def run_behavior_cloning(cfg: BCRunConfig, out_dir: str | Path,
                          expert_factory: Callable[[int], Any] | None = None,
                          data_path: str | Path | list | None = None, progress: bool = True,
                          echo: Callable[[str], None] = print,
                          fly_expert: bool = False,
                          scene_rollouts: SceneRollouts | None = None) -> dict[str, Any]:
    """Clone, optionally DAgger, save; returns the summary written to bc_metrics.json.

    `data_path`: one path or several, each an HDF5 file of `wlm generate` or a folder of
    recorded episodes (learning.recording: their labels recomputed by the expert where it did
    not act). Without a `wlm generate` file the expert flies `cfg.expert` now, unless only
    recordings are given and not `fly_expert`. `scene_rollouts`: the DAgger rounds' episodes in
    the task scenes (`cfg.dagger.scenes`; `wlm bc` supplies them)."""
    from torch.utils.tensorboard import SummaryWriter

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bc_config.json").write_text(json.dumps(jsonable(to_dict(cfg)), indent=1))
    seed_everything(cfg.bc.seed)
    torch.set_num_threads(1)  # see RunConfig.torch_threads: small nets beside MuJoCo's threads
    t_all = time.perf_counter()
    summary: dict[str, Any] = {"spec_hash": DEFAULT_SPEC.hash()}

    from .recording import is_recording, recording_transitions

    paths = [] if data_path is None else (
        [Path(p) for p in data_path] if isinstance(data_path, (list, tuple)) else [Path(data_path)])
    recordings = [p for p in paths if p.is_dir() and is_recording(p)]
    files = [p for p in paths if p not in recordings]
    fly = not files and (not recordings or fly_expert)
    needs_expert = fly or cfg.dagger.rounds > 0
    if needs_expert and expert_factory is None:
        raise ValueError("an expert is needed (no dataset given, or DAgger rounds > 0)")
    t0 = time.perf_counter()
    parts: list[Transitions] = [load_dataset(p) for p in files]
    notes = [str(p) for p in files]
    if recordings:
        parts.append(recording_transitions(recordings, expert_factory, echo=echo))
        notes.append("recordings " + ", ".join(str(p) for p in recordings))
        summary["recorded_transitions"] = len(parts[-1])
    if fly:
        n = cfg.expert.n_envs
        with make_world(SimConfig(n_envs=n, seed=cfg.expert.seed)) as world:
            flown, rs = collect(world, expert_factory(n), cfg.expert, progress=progress,
                                scaling=cfg.action)
        parts.insert(0, flown)
        notes.insert(0, f"{len(flown)} expert transitions flown now")
        summary["expert_rollout"] = rs.as_dict("expert")
    data = parts[0]
    for more in parts[1:]:
        data = data.concat(more)
    summary["data"] = notes[0] if len(notes) == 1 else notes
    summary["data_seconds"] = time.perf_counter() - t0
    train_mask, hold_mask = split_by_demo(data.demo, cfg.bc.holdout_fraction, cfg.bc.seed)
    train, held = data.subset(train_mask), data.subset(hold_mask)
    echo(f"data: {len(train)} train / {len(held)} held-out transitions "
         f"({len(np.unique(train.demo))} / {len(np.unique(held.demo))} demos)")

    model = ActorCritic(OBS_DIM, ACTION_DIM, len(COST_NAMES), cfg.network)
    bc = BehaviorCloning(model, cfg.bc, cfg.action)
    bc.fit_normalizer(train.obs, train.actions)
    tb = SummaryWriter(str(out / "tb"))
    summary["before"] = bc.evaluate(held) if len(held) else {}
    t0 = time.perf_counter()
    hist = bc.train(train, cfg.bc.epochs, held, progress=progress)
    summary["bc_seconds"] = time.perf_counter() - t0
    summary["bc"] = hist[-1] if hist else {}

    dagger_hist: list[dict[str, float]] = []
    if cfg.dagger.rounds > 0:
        n = cfg.dagger.rollout.n_envs
        t0 = time.perf_counter()

        def on_round(i: int, entry: dict[str, float]) -> None:
            for k, v in entry.items():
                tb.add_scalar(f"dagger/{k}", v, i)
            scenes = "".join(f", {k[len('scenes/'):]} {v:.0%}" for k, v in entry.items()
                             if k.startswith("scenes/") and k.endswith("_success"))
            echo(f"dagger round {i}: beta {entry['beta']:.3f}, falls "
                 f"{int(entry['dagger/falls'])}/{int(entry['dagger/episodes'])} episodes"
                 f"{scenes}, aggregate {int(entry['aggregate'])}, held-out torque RMSE "
                 f"{entry.get('heldout_torque_rmse_Nm', float('nan')):.3f} Nm")

        with make_world(SimConfig(n_envs=n, seed=cfg.dagger.rollout.seed + 1)) as world:
            _, dagger_hist = run_dagger(bc, world, expert_factory(n), cfg.dagger, train, held,
                                        progress=progress, on_round=on_round,
                                        scene_rollouts=scene_rollouts)
        summary["dagger_seconds"] = time.perf_counter() - t0
        summary["dagger"] = dagger_hist
    for entry in bc.history:
        for k, v in entry.items():
            if k != "epoch":
                tb.add_scalar(f"bc/{k}", v, int(entry["epoch"]))
    tb.close()

    bc.set_std(cfg.bc.final_std) if cfg.bc.loss == "mse" else None
    configs = {"network": jsonable(to_dict(cfg.network)), "action": to_dict(cfg.action),
               "bc": jsonable(to_dict(cfg.bc)), "dagger": jsonable(to_dict(cfg.dagger))}
    ck = save_checkpoint(out / "bc.pt", bc, configs=configs, extra={"kind": "behaviour_cloning"})
    ts = export_policy(model, out / "policy.ts",
                       meta_extra={"action_scaling": to_dict(cfg.action),
                                   "action_units": "normalised"})
    summary["final"] = bc.evaluate(held) if len(held) else {}
    summary["checkpoint"], summary["torchscript"] = str(ck), str(ts)
    summary["wall_seconds"] = time.perf_counter() - t_all
    (out / "bc_metrics.json").write_text(json.dumps(jsonable(summary), indent=1, default=float))
    return summary


def cli_overrides(cfg: BCRunConfig, epochs: int | None = None, dagger_rounds: int | None = None,
                  seed: int | None = None, expert_steps: int | None = None,
                  envs: int | None = None, randomization: str | None = None) -> BCRunConfig:
    """Apply the `wlm bc` flags on top of a config (`randomization`: a preset name of
    sim.randomization for the expert and the DAgger rollouts)."""
    bc, dagger, expert = cfg.bc, cfg.dagger, cfg.expert
    if randomization is not None:
        draws = RandomizationConfig.preset(randomization)
        expert = dataclasses.replace(expert, randomization=draws)
        dagger = dataclasses.replace(dagger, rollout=dataclasses.replace(dagger.rollout,
                                                                         randomization=draws))
    if epochs is not None:
        bc = dataclasses.replace(bc, epochs=epochs)
    if seed is not None:
        bc = dataclasses.replace(bc, seed=seed)
        expert = dataclasses.replace(expert, seed=seed)
        dagger = dataclasses.replace(dagger, rollout=dataclasses.replace(dagger.rollout, seed=seed))
    if dagger_rounds is not None:
        dagger = dataclasses.replace(dagger, rounds=dagger_rounds)
    if expert_steps is not None:
        expert = dataclasses.replace(expert, steps=expert_steps)
    if envs is not None:
        expert = dataclasses.replace(expert, n_envs=envs)
        dagger = dataclasses.replace(dagger, rollout=dataclasses.replace(dagger.rollout, n_envs=envs))
    torch.manual_seed(bc.seed)
    return dataclasses.replace(cfg, bc=bc, dagger=dagger, expert=expert)
