"""A run's actor started from a cloned one: its mean network, std and observation normaliser taken
from a checkpoint, after checking that both meant the same robot, observation and actions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from .action_scaling import ActionScaling
from .checkpoint import CheckpointMismatchError, checkpoint_problems, read_checkpoint
from .networks import ActorCritic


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
