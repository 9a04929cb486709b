"""The arm spheres' clearance from the chassis for arm joint angles alone, through Pinocchio's
model of the arm (robot_description.collision_spheres holds the spheres and the box)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .collision_spheres import ArmSpheres
from .loaders import load_pinocchio
from .spec import RobotSpec


class ArmSphereKinematics:
    """`clearance(arm_q [B, 6]) -> [B]` [m]: the smallest distance of any arm sphere to the
    chassis box (negative inside) for arm joint angles alone, e.g. a controller's arm targets.

    The spheres and the box both ride on the base, so the figure depends on the six arm joints
    only. The chain is Pinocchio's model of the arm with every other joint locked (the base at
    the origin, so its world frame is the base frame), composed for the whole batch at once in
    numpy. It equals the simulator's `Signals.arm_clearance` at the same arm angles.
    """

    def __init__(self, spec: RobotSpec, model: pin.Model | None = None):
        full = model if model is not None else load_pinocchio(spec=spec)
        keep = {full.getJointId(n) for n in spec.arm_joints}
        locked = [j for j in range(1, full.njoints) if j not in keep]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        if self.model.nq != len(spec.arm_joints):
            raise ValueError(f"the arm joints {spec.arm_joints} must be revolute (one coordinate "
                             f"each); the reduced model has nq = {self.model.nq}")
        m = self.model
        self._joints = []
        for j in range(1, m.njoints):
            place = m.jointPlacements[j]
            self._joints.append((m.parents[j], place.rotation.copy(), place.translation.copy(),
                                 _revolute_axis(m.joints[j])))
        self.spheres = ArmSpheres(spec)
        self._frames = []  # each sphere link: (parent joint, rotation, origin in that joint)
        for name in self.spheres.links:
            f = m.frames[m.getFrameId(name)]
            self._frames.append((f.parentJoint, f.placement.rotation.copy(),
                                 f.placement.translation.copy()))

    def clearance(self, arm_q: np.ndarray) -> np.ndarray:
        """[B] [m] smallest sphere-to-chassis distance at arm_q [B, 6]."""
        rot, pos = self._joint_poses(np.atleast_2d(np.asarray(arm_q, float)))
        return self.spheres.clearance([rot[j] @ r for j, r, _ in self._frames],
                                      [pos[j] + rot[j] @ t for j, _, t in self._frames])

    def _joint_poses(self, q: np.ndarray) -> tuple[list, list]:
        """Every joint's frame (rotation [B, 3, 3], origin [B, 3]) in the base frame: the chain
        composed for the whole batch at once (one Pinocchio call per world costs ~25 us)."""
        B = len(q)
        rot, pos = [np.broadcast_to(np.eye(3), (B, 3, 3))], [np.zeros((B, 3))]
        for j, (parent, place_rot, place_pos, axis) in enumerate(self._joints, start=1):
            fixed = rot[parent] @ place_rot
            pos.append(pos[parent] + rot[parent] @ place_pos)
            rot.append(fixed @ _axis_rotation(axis, q[:, j - 1]))
        return rot, pos


def _revolute_axis(joint) -> np.ndarray:
    """The unit axis [3] of a Pinocchio revolute joint model, in its own frame."""
    name = joint.shortname()
    fixed = {"JointModelRX": (1.0, 0, 0), "JointModelRY": (0, 1.0, 0), "JointModelRZ": (0, 0, 1.0)}
    if name in fixed:
        return np.array(fixed[name])
    if name == "JointModelRevoluteUnaligned":
        return np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
    raise ValueError(f"an arm joint is a {name}; the arm sphere model handles revolute joints")


def _axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations [B, 3, 3] by angle [B] [rad] about the unit axis [3] (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)
