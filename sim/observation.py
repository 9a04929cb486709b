"""The observation (sim.layout), computed vectorised over the batch from raw state arrays.

Pure array code with no engine calls, so another backend can reuse it as it is.
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.state_mapping import quat_wxyz_to_matrix

from .layout import CMD_VX, CMD_WZ, OBS_DIM, OBS_SLICES


def yaw_of(rot: np.ndarray) -> np.ndarray:
    """Yaw [rad] of rotation matrices [B, 3, 3] (z-y-x Euler convention)."""
    return np.arctan2(rot[:, 1, 0], rot[:, 0, 0])


def yaw_matrix(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rotvec_of(rot: np.ndarray) -> np.ndarray:
    """Rotation vectors [B, 3] (axis times angle, angle in [0, pi]) of rotation matrices
    [B, 3, 3]. The skew part gives 2 sin(angle) times the axis, precise up to about 2.6 rad;
    beyond, where sin(angle) fades, the rows go through the unit quaternion (`_rotvec_far`).
    A fraction of scipy's per-call cost at a training batch; the observation needs it each step."""
    r = np.asarray(rot, dtype=float)
    skew = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1)
    cos = 0.5 * (r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2] - 1.0)
    sin2 = np.linalg.norm(skew, axis=-1)  # 2 sin(angle)
    angle = np.arctan2(0.5 * sin2, cos)
    out = skew * np.where(sin2 > 1e-12, angle / np.maximum(sin2, 1e-12), 0.5)[:, None]
    far = np.flatnonzero(cos < -0.85)
    if far.size:
        out[far] = _rotvec_far(r[far])
    return out


def _rotvec_far(r: np.ndarray) -> np.ndarray:
    """rotvec_of through the quaternion, dividing by its largest component (Shepperd)."""
    n = r.shape[0]
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    # 4 w^2 = 1 + trace, 4 x^2 = 1 + 2 r00 - trace, ...: the largest candidate, the largest part
    cand = np.stack([trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], -1)
    pick = cand.argmax(-1)
    big = 0.5 * np.sqrt(np.maximum(1.0 + 2.0 * cand[np.arange(n), pick] - trace, 0.0))  # >= 0.5
    a, b, c = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    p, q, s = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    zero = np.zeros(n)
    # row k: 4 * big * (w, x, y, z) when component k (w, x, y, z) is the largest
    rows = np.stack([np.stack([zero, a, b, c], -1), np.stack([a, zero, p, q], -1),
                     np.stack([b, p, zero, s], -1), np.stack([c, q, s, zero], -1)], 1)
    quat = rows[np.arange(n), pick] / (4.0 * big[:, None])
    quat[np.arange(n), pick] = big
    quat *= np.where(quat[:, 0] < 0.0, -1.0, 1.0)[:, None]  # w >= 0: angle in [0, pi]
    w, v = quat[:, 0], quat[:, 1:]
    sin_half = np.linalg.norm(v, axis=-1)
    return v * (2.0 * np.arctan2(sin_half, w) / np.maximum(sin_half, 1e-12))[:, None]


def world_to_arm_frame(p_world: np.ndarray, base_pos: np.ndarray, yaw: np.ndarray,
                       mount_offset: np.ndarray) -> np.ndarray:
    """Points [B, 3] from the world into the arm frame (yaw frame at base origin + mount offset)."""
    return np.einsum("bji,bj->bi", yaw_matrix(yaw), p_world - base_pos) - mount_offset


def arm_frame_to_world(p_arm: np.ndarray, base_pos: np.ndarray, yaw: np.ndarray,
                       mount_offset: np.ndarray) -> np.ndarray:
    return base_pos + np.einsum("bij,bj->bi", yaw_matrix(yaw), p_arm + mount_offset)


def velocity_in_yaw_frame(qpos: np.ndarray, qvel: np.ndarray, base_rot: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(base linear velocity in the yaw frame [B, 3] [m/s], world-z yaw rate [B] [rad/s]) from
    MuJoCo's free-joint qpos/qvel (linear velocity in the world, angular in the body frame);
    base_rot [B, 3, 3]: the base orientation of qpos, if already known."""
    rot = quat_wxyz_to_matrix(qpos[:, 3:7]) if base_rot is None else base_rot
    yaw = yaw_of(rot)
    c, s = np.cos(yaw), np.sin(yaw)
    vel_yaw = np.stack([c * qvel[:, 0] + s * qvel[:, 1], -s * qvel[:, 0] + c * qvel[:, 1],
                        qvel[:, 2]], -1)
    return vel_yaw, np.einsum("bj,bj->b", rot[:, 2, :], qvel[:, 3:6])


@dataclass(frozen=True)
class StateIndex:
    """Where each observed joint sits in MuJoCo's qpos and qvel."""

    leg_q: np.ndarray
    leg_v: np.ndarray
    wheel_v: np.ndarray
    arm_q: np.ndarray
    arm_v: np.ndarray
    finger_q: np.ndarray  # the gripper's two finger joints [m of travel, 0 closed]

    @classmethod
    def from_model(cls, mj_model, spec: RobotSpec = DEFAULT_SPEC) -> "StateIndex":
        def qadr(names):
            return np.array([mj_model.joint(n).qposadr[0] for n in names])

        def vadr(names):
            return np.array([mj_model.joint(n).dofadr[0] for n in names])

        return cls(qadr(spec.leg_joints), vadr(spec.leg_joints), vadr(spec.wheel_joints),
                   qadr(spec.arm_joints), vadr(spec.arm_joints), qadr(spec.gripper_joints))


@functools.cache
def robot_state_index() -> StateIndex:
    """The StateIndex of the robot's own model: where its joints sit in `WorldState.qpos` and
    `.qvel` (the robot's prefix of any scene's), for code that holds a state but no world."""
    from wlm.robot_description.loaders import load_mujoco

    return StateIndex.from_model(load_mujoco())


class CommandErrorIntegral:
    """Per world, the integrals of the velocity-command errors since the episode start:
    [forward speed (yaw frame) - cmd_vx] [m] and [yaw rate - cmd_wz] [rad], each clipped to its
    limit (anti-windup).

    They are the integral states of a PI speed loop, which the WBC keeps for itself; in the
    observation they let a policy hold the commanded speed under loads it is not told about (an
    unknown payload shifts the balance point, and state feedback alone then settles off the
    command). A robot computes them from its state estimate and the commands it was given.
    """

    def __init__(self, n: int, limits: tuple[float, float]):
        self.limits = np.asarray(limits, dtype=float)
        self.value = np.zeros((n, 2))

    def reset(self, ids: np.ndarray) -> None:
        self.value[ids] = 0.0

    def update(self, vx_yaw: np.ndarray, yaw_rate: np.ndarray, commands: np.ndarray,
               dt: float) -> None:
        """One control period `dt` [s] at the measured vx_yaw [B] [m/s] and yaw_rate [B] [rad/s]
        under commands [B, 8]."""
        err = np.stack([vx_yaw - commands[:, CMD_VX], yaw_rate - commands[:, CMD_WZ]], -1)
        self.value = np.clip(self.value + dt * err, -self.limits, self.limits)


def compute_observation(qpos: np.ndarray, qvel: np.ndarray, gripper_pos_world: np.ndarray,
                        gripper_quat_world: np.ndarray, commands: np.ndarray, index: StateIndex,
                        mount_offset: np.ndarray, error_integral: np.ndarray,
                        out: np.ndarray | None = None, base_rot: np.ndarray | None = None,
                        gripper_rot: np.ndarray | None = None) -> np.ndarray:
    """[B, OBS_DIM] observation; commands [B, 8] as in BatchedWorld.set_commands,
    error_integral [B, 2] from CommandErrorIntegral. base_rot and gripper_rot [B, 3, 3]: the
    rotation matrices of the base and gripper quaternions, if the caller holds them already."""
    n = qpos.shape[0]
    obs = np.empty((n, OBS_DIM)) if out is None else out
    rot = quat_wxyz_to_matrix(qpos[:, 3:7]) if base_rot is None else base_rot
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
    grip_rot = quat_wxyz_to_matrix(gripper_quat_world) if gripper_rot is None else gripper_rot
    obs[:, s["gripper_rotvec_yaw"]] = rotvec_of(np.einsum("bji,bjk->bik", yaw_matrix(yaw), grip_rot))
    obs[:, s["cmd_vx"].start:s["cmd_gripper_rotvec_yaw"].stop] = commands
    obs[:, s["vx_error_integral"]] = error_integral[:, 0:1]
    obs[:, s["wz_error_integral"]] = error_integral[:, 1:2]
    return obs
