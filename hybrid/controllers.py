"""The controllers the hybrid package drives, found by name: "wbc", "policy", "hybrid".

- "wbc": `wbc.batched.BatchedWbc`.
- "policy": `learning.policy.PolicyController`; when no policy (module or checkpoint) is available
  the caller may fall back to the WBC and say so (`PolicyUnavailable` carries the reason).
- "hybrid": `hybrid.supervisor.Supervisor` over the two.
"""

from __future__ import annotations

from pathlib import Path


class PolicyUnavailable(RuntimeError):
    """No learned policy can be loaded (module missing or no checkpoint)."""


def make_wbc(n_envs: int):
    """The batched whole-body controller (wbc.batched.BatchedWbc)."""
    from wbc.batched import BatchedWbc

    return BatchedWbc(n_envs)


def wbc_command_ranges() -> dict[str, tuple[float, float]]:
    """The velocity commands the WBC follows: its speed reference saturates at vx_max [m/s]."""
    from wbc.config import WbcConfig

    vx_max = WbcConfig().vx_max
    return {"vx": (-vx_max, vx_max)}


def load_policy(n_envs: int, checkpoint: Path | None = None, guarded: bool = True):
    """The learned policy as a Controller, or PolicyUnavailable saying why not. guarded: with
    its chassis guard on the arm targets (learning.arm_guard), else the network's targets."""
    try:
        from learning.arm_guard import ArmGuardConfig
        from learning.policy import PolicyController, default_checkpoint
    except ImportError as exc:
        raise PolicyUnavailable(f"no learned policy yet (learning.policy: {exc})") from exc
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint()
    if path is None or not Path(path).is_file():
        raise PolicyUnavailable(f"no policy checkpoint at {path}")
    return PolicyController.load(path, arm_guard=ArmGuardConfig() if guarded else None)


def load_critic(checkpoint: Path | None = None):
    """The constraint critic of a training checkpoint as `obs [B, OBS_DIM] -> [B, K]` (numpy), or None
    (TorchScript export, no checkpoint, or a checkpoint without a constraint critic).

    Its outputs are discounted cost returns (learning.p3o), not per-step costs: the critic
    monitor's thresholds must be set in those units."""
    try:
        import torch

        from learning.policy import default_checkpoint, is_torchscript, model_from_checkpoint
    except ImportError:
        return None
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint()
    if not path.is_file() or is_torchscript(path):
        return None
    model, _ = model_from_checkpoint(path)
    if model.cost_critic is None:
        return None

    @torch.no_grad()
    def predict(obs):
        import numpy as np

        x = torch.as_tensor(np.nan_to_num(np.asarray(obs, dtype=np.float32)))
        return model.cost_value(x).double().numpy()

    return predict
