"""Per-step reward terms and constraint costs of the task, from the batched world's signals.

Shared by the RL environment and the expert-data generator, so both score a step alike. Holds
the little state the terms need between steps: last forward speed, last leg joint speeds and the
body-position command integrated from the velocity command.
"""

from __future__ import annotations

import numpy as np

from wlm.sim.layout import OBS_SLICES
from wlm.sim.world import BatchedWorld

from .rewards import CostSet, RewardConfig, RewardInputs, RewardSet, integrate_velocity_command


class RewardTracker:
    def __init__(self, n_envs: int, dt: float, config: RewardConfig | None = None):
        self.dt = dt
        self.rewards = RewardSet(config)
        self.costs = CostSet(config)
        self._vx_last = np.zeros(n_envs)
        self._leg_qd_last = np.zeros((n_envs, 4))
        self._p_base_cmd = np.zeros((n_envs, 2))
        self._yaw_cmd = np.zeros(n_envs)

    def reset(self, world: BatchedWorld, ids: np.ndarray) -> None:
        """Start the given worlds' episodes from their current state."""
        sig, obs = world.signals(), world.observe()
        self._p_base_cmd[ids] = sig.base_pos_world[ids, :2]
        self._yaw_cmd[ids] = sig.base_yaw[ids]
        self._vx_last[ids] = sig.base_vel_yaw[ids, 0]
        self._leg_qd_last[ids] = obs[ids, OBS_SLICES["leg_qd"]]

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"vx_last": self._vx_last.copy(), "leg_qd_last": self._leg_qd_last.copy(),
                "p_base_cmd": self._p_base_cmd.copy(), "yaw_cmd": self._yaw_cmd.copy()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for k, v in state.items():
            setattr(self, f"_{k}", np.array(v))

    def step(self, world: BatchedWorld, obs: np.ndarray):
        """(reward [B], {term: [B]}, costs [B, K]) of the step that led to `obs`."""
        sig = world.signals()
        cmd = obs[:, OBS_SLICES["cmd_vx"].start:]
        vx = sig.base_vel_yaw[:, 0]
        leg_qd = obs[:, OBS_SLICES["leg_qd"]]
        self._p_base_cmd, self._yaw_cmd = integrate_velocity_command(
            self._p_base_cmd, self._yaw_cmd, cmd[:, 0], cmd[:, 1], self.dt)
        inputs = RewardInputs(
            vx=vx, vx_cmd=cmd[:, 0], vx_last=self._vx_last, wz=sig.yaw_rate, wz_cmd=cmd[:, 1],
            projected_gravity=obs[:, OBS_SLICES["projected_gravity_body"]],
            torques=np.concatenate([sig.applied_torque, sig.arm_torque], axis=1),
            leg_qd=leg_qd, leg_qdd=(leg_qd - self._leg_qd_last) / self.dt,
            p_ee=obs[:, OBS_SLICES["gripper_pos_arm"]],
            p_ee_cmd=obs[:, OBS_SLICES["cmd_gripper_pos_arm"]],
            rotvec_ee=obs[:, OBS_SLICES["gripper_rotvec_yaw"]],
            rotvec_ee_cmd=obs[:, OBS_SLICES["cmd_gripper_rotvec_yaw"]],
            p_base=sig.base_pos_world[:, :2], p_base_cmd=self._p_base_cmd,
            arm_q=obs[:, OBS_SLICES["arm_q"]], arm_centroid=sig.arm_com_world,
            base_centroid=sig.base_com_world, arm_contact_forces=sig.arm_contact_force,
            arm_clearance=sig.arm_clearance if "arm_clearance" in self.rewards.active else None)
        reward, terms = self.rewards.compute(inputs)
        costs, _ = self.costs.compute(inputs)
        self._vx_last, self._leg_qd_last = vx, leg_qd
        return reward, terms, costs
