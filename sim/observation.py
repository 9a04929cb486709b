"""The 46-d observation (sim.layout), computed vectorised over the batch from raw state arrays.

Pure array code with no engine calls, so another backend can reuse it as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from robot_description import DEFAULT_SPEC, RobotSpec
from robot_description.state_mapping import quat_wxyz_to_matrix

from .layout import OBS_DIM, OBS_SLICES


def yaw_of(rot: np.ndarray) -> np.ndarray:
    """Yaw [rad] of rotation matrices [B, 3, 3] (z-y-x Euler convention)."""
    return np.arctan2(rot[:, 1, 0], rot[:, 0, 0])


def yaw_matrix(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rotvec_of(rot: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(rot).as_rotvec()


def world_to_arm_frame(p_world: np.ndarray, base_pos: np.ndarray, yaw: np.ndarray,
                       mount_offset: np.ndarray) -> np.ndarray:
    """Points [B, 3] from the world into the arm frame (yaw frame at base origin + mount offset)."""
    return np.einsum("bji,bj->bi", yaw_matrix(yaw), p_world - base_pos) - mount_offset


def arm_frame_to_world(p_arm: np.ndarray, base_pos: np.ndarray, yaw: np.ndarray,
                       mount_offset: np.ndarray) -> np.ndarray:
    return base_pos + np.einsum("bij,bj->bi", yaw_matrix(yaw), p_arm + mount_offset)


@dataclass(frozen=True)
class StateIndex:
    """Where each observed joint sits in MuJoCo's qpos and qvel."""

    leg_q: np.ndarray
    leg_v: np.ndarray
    wheel_v: np.ndarray
    arm_q: np.ndarray
    arm_v: np.ndarray

    @classmethod
    def from_model(cls, mj_model, spec: RobotSpec = DEFAULT_SPEC) -> "StateIndex":
        def qadr(names):
            return np.array([mj_model.joint(n).qposadr[0] for n in names])

        def vadr(names):
            return np.array([mj_model.joint(n).dofadr[0] for n in names])

        return cls(qadr(spec.leg_joints), vadr(spec.leg_joints), vadr(spec.wheel_joints),
                   qadr(spec.arm_joints), vadr(spec.arm_joints))


def compute_observation(qpos: np.ndarray, qvel: np.ndarray, gripper_pos_world: np.ndarray,
                        gripper_quat_world: np.ndarray, commands: np.ndarray, index: StateIndex,
                        mount_offset: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """[B, 46] observation; commands [B, 8] as in BatchedWorld.set_commands."""
    n = qpos.shape[0]
    obs = np.empty((n, OBS_DIM)) if out is None else out
    rot = quat_wxyz_to_matrix(qpos[:, 3:7])
    yaw = yaw_of(rot)
    s = OBS_SLICES
    obs[:, s["base_height"]] = qpos[:, 2:3]
    obs[:, s["base_lin_vel_body"]] = np.einsum("bji,bj->bi", rot, qvel[:, 0:3])
    obs[:, s["base_ang_vel_body"]] = qvel[:, 3:6]
    obs[:, s["projected_gravity_body"]] = -rot[:, 2, :]
    obs[:, s["leg_q"]] = qpos[:, index.leg_q]
    obs[:, s["leg_qd"]] = qvel[:, index.leg_v]
    obs[:, s["wheel_qd"]] = qvel[:, index.wheel_v]
    obs[:, s["arm_q"]] = qpos[:, index.arm_q]
    obs[:, s["arm_qd"]] = qvel[:, index.arm_v]
    obs[:, s["gripper_pos_arm"]] = world_to_arm_frame(gripper_pos_world, qpos[:, 0:3], yaw,
                                                      mount_offset)
    grip_rot = quat_wxyz_to_matrix(gripper_quat_world)
    obs[:, s["gripper_rotvec_yaw"]] = rotvec_of(np.einsum("bji,bjk->bik", yaw_matrix(yaw), grip_rot))
    obs[:, s["cmd_vx"].start:s["cmd_gripper_rotvec_yaw"].stop] = commands
    return obs
