"""A batch of whole-body controllers behind the `sim.protocol.Controller` interface."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from sim.layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ

from .config import WbcConfig
from .controller import WholeBodyController


class BatchedWbc:
    """One `WholeBodyController` per world; `act` steps each on its own world's state."""

    def __init__(self, n_envs: int, cfg: WbcConfig | None = None):
        self.cfg = cfg or WbcConfig()
        self.controllers = [WholeBodyController(self.cfg) for _ in range(n_envs)]

    @property
    def n_envs(self) -> int:
        return len(self.controllers)

    def reset(self, env_ids: np.ndarray, state) -> None:
        for i in np.atleast_1d(env_ids):
            self.controllers[i].reset(state.q[i])

    def follow_arm(self, env_ids: np.ndarray, state) -> None:
        """The given worlds' arms were driven by another controller: each IK restarts from the
        measured arm (`WholeBodyController.follow_arm`)."""
        for i in np.atleast_1d(env_ids):
            self.controllers[i].follow_arm(state.q[i])

    def act(self, obs: np.ndarray, state, commands: np.ndarray) -> np.ndarray:
        """commands [B, 8]: vx, wz, gripper target (arm frame), target rotvec (yaw frame)."""
        out = np.empty((len(self.controllers), 12))
        for i, ctl in enumerate(self.controllers):
            c = commands[i]
            out[i] = ctl.compute(state.q[i], state.v[i], c[CMD_VX], c[CMD_WZ], c[CMD_GRIPPER_POS],
                                 c[CMD_GRIPPER_ROTVEC])
        return out

    def modes(self) -> list[str]:
        """Per world, the mode of the last step: nominal, qp_fallback or safe."""
        return [c.info.mode for c in self.controllers]

    def stats(self) -> dict:
        """Fault counters summed over the batch."""
        total: dict[str, int] = {}
        for c in self.controllers:
            for key, value in asdict(c.counters).items():
                total[key] = total.get(key, 0) + int(value)
        return total
