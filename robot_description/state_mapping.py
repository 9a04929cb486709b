"""The one mapping between MuJoCo's state convention and Pinocchio's (both sim and wbc use it).

| quantity            | MuJoCo (qpos/qvel)                     | Pinocchio (q/v)                     |
|---------------------|----------------------------------------|-------------------------------------|
| base position       | qpos[0:3], world                        | q[0:3], world                       |
| base orientation    | qpos[3:7] quaternion (w, x, y, z)       | q[3:7] quaternion (x, y, z, w)      |
| base linear vel.    | qvel[0:3], world frame                  | v[0:3], base frame (R^T v_world)    |
| base angular vel.   | qvel[3:6], base frame                   | v[3:6], base frame                  |
| continuous (wheel)  | one angle theta                         | (cos theta, sin theta)              |
| joint order         | MJCF nesting order                      | URDF parse order                    |

Generalised forces follow the velocity map: with v_pin = T(q) v_mj, tau_mj = T^T tau_pin. All
functions take batches (leading dimension B) or single vectors.

Scenes: a MuJoCo model may hold more than the robot (a door on its hinge, a handle). The robot is
the body tree of the model's first free joint; its joints must come first in qpos and qvel (a
scene is composed robot first), so that the robot's coordinates are the prefixes
qpos[:nq_mj] and qvel[:nv]. Every other joint is an object joint (`object_joints`): it stays in
MuJoCo's full state and never enters the mapping. On a robot-only model the prefixes are the
whole state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def quat_wxyz_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of unit quaternions [..., 4] in (w, x, y, z) order."""
    quat = np.asarray(quat, dtype=float)
    w, x, y, z = (quat[..., k] for k in range(4))
    out = np.empty(quat.shape[:-1] + (3, 3))  # filled in place: called several times a step
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


@dataclass(frozen=True)
class _JointSlot:
    name: str
    mj_q: int  # qpos address
    mj_v: int  # dof address
    pin_q: int
    pin_v: int
    continuous: bool  # pin stores (cos, sin)


def robot_joint_ids(mj_model) -> list[int]:
    """Joint ids of the robot: the body tree of the model's first free joint, free joint first."""
    import mujoco

    free = [j for j in range(mj_model.njnt) if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if not free:
        raise ValueError("the MuJoCo model has no free joint: no floating-base robot in it")
    root = mj_model.body_rootid[mj_model.jnt_bodyid[free[0]]]
    return [j for j in range(mj_model.njnt) if mj_model.body_rootid[mj_model.jnt_bodyid[j]] == root]


class StateMapping:
    """Index maps between a MuJoCo model (the robot, maybe in a scene) and a Pinocchio model of
    the same robot."""

    def __init__(self, mj_model, pin_model):
        import mujoco

        robot = robot_joint_ids(mj_model)
        size_q = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4}
        size_v = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}
        sq = [size_q.get(int(mj_model.jnt_type[j]), 1) for j in robot]
        sv = [size_v.get(int(mj_model.jnt_type[j]), 1) for j in robot]
        self.nq_mj, self.nv = sum(sq), sum(sv)  # the robot's qpos size and dofs
        # blocks are disjoint: all of them inside [0, size) means they tile the prefix
        end_q = max(int(mj_model.jnt_qposadr[j]) + n for j, n in zip(robot, sq))
        end_v = max(int(mj_model.jnt_dofadr[j]) + n for j, n in zip(robot, sv))
        if end_q != self.nq_mj or end_v != self.nv:
            raise ValueError("the robot's joints must come first in MuJoCo's qpos and qvel: "
                             "compose a scene with the robot before any object")
        self.object_joints = tuple(
            mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(mj_model.njnt) if j not in set(robot))
        self.nq_pin = pin_model.nq
        if pin_model.nv != self.nv:
            raise ValueError(f"models disagree on the robot's nv: MuJoCo {self.nv}, "
                             f"Pinocchio {pin_model.nv}")
        slots = []
        for j in robot:
            jtype = mj_model.jnt_type[j]
            if jtype == mujoco.mjtJoint.mjJNT_FREE:
                continue
            name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, j)
            if not pin_model.existJointName(name):
                raise ValueError(f"joint {name!r} of the MJCF is missing from the URDF model")
            pj = pin_model.joints[pin_model.getJointId(name)]
            slots.append(_JointSlot(name, int(mj_model.jnt_qposadr[j]), int(mj_model.jnt_dofadr[j]),
                                    pj.idx_q, pj.idx_v, pj.nq == 2))
        self.slots = tuple(slots)
        self._mj_q = np.array([s.mj_q for s in slots])
        self._mj_v = np.array([s.mj_v for s in slots])
        self._pin_v = np.array([s.pin_v for s in slots])
        scalar = [s for s in slots if not s.continuous]
        cont = [s for s in slots if s.continuous]
        self._sc_mj, self._sc_pin = np.array([s.mj_q for s in scalar]), np.array([s.pin_q for s in scalar])
        self._ct_mj, self._ct_pin = np.array([s.mj_q for s in cont]), np.array([s.pin_q for s in cont])
        # permutation of the generalised velocity: v_pin[perm_pin] = T-rotated v_mj[perm_mj]
        self.v_perm_mj_to_pin = np.empty(self.nv, dtype=int)  # v_pin = v_mj_rot[perm]
        self.v_perm_mj_to_pin[:6] = np.arange(6)
        self.v_perm_mj_to_pin[self._pin_v] = self._mj_v

    # ---- configuration -----------------------------------------------------------------------
    def q_mj_to_pin(self, qpos: np.ndarray) -> np.ndarray:
        qpos = np.asarray(qpos, dtype=float)
        q = np.zeros(qpos.shape[:-1] + (self.nq_pin,))
        q[..., 0:3] = qpos[..., 0:3]
        q[..., 3:6] = qpos[..., 4:7]
        q[..., 6] = qpos[..., 3]
        q[..., self._sc_pin] = qpos[..., self._sc_mj]
        theta = qpos[..., self._ct_mj]
        q[..., self._ct_pin] = np.cos(theta)
        q[..., self._ct_pin + 1] = np.sin(theta)
        return q

    def q_pin_to_mj(self, q: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
        """MuJoCo's qpos of Pinocchio's q; a continuous joint's angle (a wheel's, unbounded in
        qpos) in (-pi, pi], or the one nearest its angle in `near` (a qpos) when given."""
        q = np.asarray(q, dtype=float)
        qpos = np.zeros(q.shape[:-1] + (self.nq_mj,))
        qpos[..., 0:3] = q[..., 0:3]
        qpos[..., 3] = q[..., 6]
        qpos[..., 4:7] = q[..., 3:6]
        qpos[..., self._sc_mj] = q[..., self._sc_pin]
        theta = np.arctan2(q[..., self._ct_pin + 1], q[..., self._ct_pin])
        if near is not None:
            ref = np.asarray(near, dtype=float)[..., self._ct_mj]
            theta = ref + (theta - ref + np.pi) % (2 * np.pi) - np.pi
        qpos[..., self._ct_mj] = theta
        return qpos

    # ---- velocity and force ------------------------------------------------------------------
    def base_rotation(self, qpos: np.ndarray) -> np.ndarray:
        return quat_wxyz_to_matrix(np.asarray(qpos)[..., 3:7])

    def v_mj_to_pin(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        qvel = np.asarray(qvel, dtype=float)
        v = qvel[..., self.v_perm_mj_to_pin].copy()
        rot = self.base_rotation(qpos)
        v[..., 0:3] = np.einsum("...ji,...j->...i", rot, qvel[..., 0:3])
        return v

    def v_pin_to_mj(self, qpos: np.ndarray, v: np.ndarray) -> np.ndarray:
        """qvel = T^-1 v (`velocity_map`)."""
        v = np.asarray(v, dtype=float)
        qvel = np.zeros_like(v)
        qvel[..., self.v_perm_mj_to_pin] = v
        rot = self.base_rotation(qpos)
        qvel[..., 0:3] = np.einsum("...ij,...j->...i", rot, v[..., 0:3])
        return qvel

    def velocity_map(self, qpos: np.ndarray) -> np.ndarray:
        """T with v_pin = T v_mj, for one configuration: [nv, nv]."""
        T = np.zeros((self.nv, self.nv))
        T[np.arange(self.nv), self.v_perm_mj_to_pin] = 1.0
        T[0:3, 0:3] = self.base_rotation(qpos).T
        return T

    def force_pin_to_mj(self, qpos: np.ndarray, tau_pin: np.ndarray) -> np.ndarray:
        """Generalised force in MuJoCo's coordinates, tau_mj = T^T tau_pin. T is a permutation
        with one rotation block, so T^T = T^-1 and forces map back as velocities do."""
        return self.v_pin_to_mj(qpos, tau_pin)

    def mass_matrix_pin_to_mj(self, qpos: np.ndarray, M_pin: np.ndarray) -> np.ndarray:
        T = self.velocity_map(qpos)
        return T.T @ M_pin @ T

    def bias_pin_to_mj(self, qpos: np.ndarray, qvel: np.ndarray, nle_pin: np.ndarray,
                       M_pin: np.ndarray) -> np.ndarray:
        """MuJoCo's qfrc_bias from Pinocchio's nle at the mapped state.

        MuJoCo's free-joint linear acceleration is the world-frame derivative, Pinocchio's is the
        derivative of the body-frame velocity; the difference, T_dot v = -omega x v_body, enters
        the bias: qfrc_bias = T^T (nle + M T_dot v).
        """
        v = self.v_mj_to_pin(qpos, qvel)
        tdot_v = np.zeros(self.nv)
        tdot_v[0:3] = -np.cross(v[3:6], v[0:3])
        return self.force_pin_to_mj(qpos, nle_pin + M_pin @ tdot_v)

    def joint_index(self, names, space: str = "mj_v") -> np.ndarray:
        """Addresses of the named joints: space is one of mj_q, mj_v, pin_q, pin_v."""
        by_name = {s.name: s for s in self.slots}
        missing = [n for n in names if n not in by_name]
        if missing:
            raise KeyError(f"unknown joint(s) {missing}; known: {sorted(by_name)}")
        return np.array([getattr(by_name[n], space) for n in names], dtype=int)
