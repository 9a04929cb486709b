"""A batch of whole-body controllers behind the `sim.protocol.Controller` interface."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pinocchio as pin

from wlm.sim.layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ

from .config import WbcConfig
from .controller import WholeBodyController


class BatchedWbc:
    """One `WholeBodyController` per world, each keeping its world's state; `act` steps them
    together (`WholeBodyController.compute_batch`)."""

    def __init__(self, n_envs: int, cfg: WbcConfig | None = None):
        self.cfg = cfg or WbcConfig()
        self.controllers = [WholeBodyController(self.cfg) for _ in range(n_envs)]

    @property
    def n_envs(self) -> int:
        return len(self.controllers)

    def reset(self, env_ids: np.ndarray, state) -> None:
        for i in np.atleast_1d(env_ids):
            self.controllers[i].reset(state.q[i])

    def take_over(self, env_ids: np.ndarray, state) -> None:
        """The given worlds were driven by another controller until now: `reset` from the
        measured state, and the balance's gains re-solved at its first step there."""
        self.reset(env_ids, state)
        for i in np.atleast_1d(env_ids):
            self.controllers[i].balance.forget_gains()

    def take_over_base(self, env_ids: np.ndarray, forward_speed: np.ndarray,
                       yaw_rate: np.ndarray) -> None:
        """The given worlds were balanced by another controller while this one drove the arm:
        the balance loop restarts (integrators, traction bound, gains re-solved) with its speed
        references at the measured forward speed [m/s] and yaw rate [rad/s], so that taking
        over a moving robot does not brake it towards a reference ramping up from rest; the
        arm's IK keeps its state."""
        for k, i in enumerate(np.atleast_1d(env_ids)):
            bal = self.controllers[i].balance
            bal.reset()
            bal.forget_gains()
            bal.vx_ref, bal.wz_ref = float(forward_speed[k]), float(yaw_rate[k])

    def follow_arm(self, env_ids: np.ndarray, state) -> None:
        """The given worlds' arms were driven by another controller: each IK restarts from the
        measured arm (`WholeBodyController.follow_arm`)."""
        for i in np.atleast_1d(env_ids):
            self.controllers[i].follow_arm(state.q[i])

    def act(self, obs: np.ndarray, state, commands: np.ndarray) -> np.ndarray:
        """commands [B, 8]: vx, wz, gripper target (arm frame), target rotvec (yaw frame)."""
        return self._step(self.controllers, np.asarray(state.q, float),
                          np.asarray(state.v, float), np.asarray(commands, float))

    def act_rows(self, env_ids: np.ndarray, obs: np.ndarray, state, commands: np.ndarray
                 ) -> np.ndarray:
        """`act` for the worlds `env_ids` alone, [len(env_ids), 12]; the other worlds'
        controllers are not stepped (a supervisor asks only for the worlds it hands over)."""
        ids = np.atleast_1d(np.asarray(env_ids, dtype=int))
        return self._step([self.controllers[i] for i in ids], np.asarray(state.q, float)[ids],
                          np.asarray(state.v, float)[ids], np.asarray(commands, float)[ids])

    @staticmethod
    def _step(controllers: list[WholeBodyController], q: np.ndarray, v: np.ndarray,
              commands: np.ndarray) -> np.ndarray:
        rotvec = commands[:, CMD_GRIPPER_ROTVEC]
        R = np.array([pin.exp3(r) if np.isfinite(r).all() else np.full((3, 3), np.nan)
                      for r in rotvec])
        return WholeBodyController.compute_batch(
            controllers, q, v, commands[:, CMD_VX], commands[:, CMD_WZ],
            commands[:, CMD_GRIPPER_POS], R)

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
