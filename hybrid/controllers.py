"""The controllers the hybrid package drives, found by name: "wbc", "policy", "hybrid".

- "wbc": `wbc.batched.BatchedWbc` when that module exists; until it lands, `SerialWbc` below
  loops `wbc.controller.WholeBodyController` over the worlds (the same Controller protocol).
- "policy": `learning.policy.PolicyController`; when no policy (module or checkpoint) is available
  the caller may fall back to the WBC and say so (`PolicyUnavailable` carries the reason).
- "hybrid": `hybrid.supervisor.Supervisor` over the two.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.world import WorldState


class PolicyUnavailable(RuntimeError):
    """No learned policy can be loaded (module missing or no checkpoint)."""


class SerialWbc:
    """Controller protocol over a batch: one `WholeBodyController` per world, stepped in turn.

    commands [B, 8]: vx [m/s], wz [rad/s], gripper target xyz (arm frame) [m], rotvec (yaw frame).
    """

    def __init__(self, n_envs: int):
        from wbc.controller import WholeBodyController

        self.ctrls = [WholeBodyController() for _ in range(n_envs)]

    def reset(self, env_ids: np.ndarray, state: WorldState) -> None:
        for i in np.atleast_1d(env_ids):
            self.ctrls[int(i)].reset(state.q[int(i)])

    def act(self, obs: np.ndarray, state: WorldState, commands: np.ndarray) -> np.ndarray:
        out = np.zeros((len(self.ctrls), 12))
        for i, c in enumerate(self.ctrls):
            cmd = commands[i]
            out[i] = c.compute(state.q[i], state.v[i], float(cmd[0]), float(cmd[1]), cmd[2:5],
                               cmd[5:8])
        return out

    def stats(self) -> dict:
        keys = ("qp_failed", "qp_timeout", "ik_failed", "balance_diverged", "invalid_input")
        return {k: int(sum(getattr(c.counters, k) for c in self.ctrls)) for k in keys}


def make_wbc(n_envs: int):
    """The batched WBC (wbc.batched.BatchedWbc, or SerialWbc until it exists)."""
    try:
        from wbc.batched import BatchedWbc
    except ImportError:
        return SerialWbc(n_envs)
    return BatchedWbc(n_envs)


def load_policy(n_envs: int, checkpoint: Path | None = None):
    """The learned policy as a Controller, or PolicyUnavailable saying why not."""
    try:
        from learning.policy import PolicyController, default_checkpoint
    except ImportError as exc:
        raise PolicyUnavailable(f"no learned policy yet (learning.policy: {exc})") from exc
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint()
    if path is None or not Path(path).is_file():
        raise PolicyUnavailable(f"no policy checkpoint at {path}")
    return PolicyController.load(path)
