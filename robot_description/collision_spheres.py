"""The arm's collision geometry as spheres, and the signed distance of points to a box.

Each arm geom of the robot spec (capsules, the palm box) is covered by spheres on the link that
carries it; the chassis is the base's box (`params.base_box_center`, `params.base_half_size`, base
frame). The WBC's arm IK keeps the spheres clear of the box (wbc.clearance) and the simulator
reports the same clearance for the learned policy's rewards (sim.mujoco_world), so both measure
one geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .spec import GROUP_ARM, RobotSpec


@dataclass(frozen=True)
class Sphere:
    frame: str  # link whose frame carries the sphere
    centre: np.ndarray  # [3] [m] in that frame
    radius: float  # [m]


def arm_spheres(spec: RobotSpec, spacing: float = 0.05) -> list[Sphere]:
    """Spheres covering every arm geom of the spec except the arm's own base column (which
    stands on the chassis): capsules by spheres along their axis, boxes by one sphere per half
    of their longest side."""
    out = []
    for name in spec.arm_links[1:]:
        for g in spec.link(name).geoms:
            if g.group != GROUP_ARM:
                continue
            R = pin.rpy.rpyToMatrix(*g.rpy)
            pos = np.asarray(g.pos, float)
            if g.kind == "capsule":
                r, half = g.size
                n = max(2, int(np.ceil(2 * half / spacing)) + 1)
                for s in np.linspace(-half, half, n):
                    out.append(Sphere(name, pos + R[:, 2] * s, r))
            elif g.kind == "box":
                h = np.asarray(g.size, float)
                k = int(np.argmax(h))
                rest = h.copy()
                rest[k] *= 0.5
                for s in (-0.5, 0.5):
                    c = np.zeros(3)
                    c[k] = s * h[k]
                    out.append(Sphere(name, pos + R @ c, float(np.linalg.norm(rest))))
    return out


_AXES = np.eye(3)


def box_distance(p: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance [m] from points p [..., 3] to an axis-aligned box (negative inside)."""
    q = np.abs(np.asarray(p, float) - centre) - half
    outside = np.maximum(q, 0.0)
    d_out = np.sqrt(np.einsum("...i,...i->...", outside, outside))
    return np.where(d_out > 0, d_out, q.max(axis=-1))


def box_normal(p: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The unit direction [..., 3] in which `box_distance` grows fastest at points p: outside,
    from the box's nearest point towards p; inside, out of the nearest face."""
    rel = np.asarray(p, float) - centre
    q = np.abs(rel) - half
    outside = np.maximum(q, 0.0)
    d_out = np.sqrt(np.einsum("...i,...i->...", outside, outside))
    direction = np.where((d_out > 0)[..., None], outside / np.maximum(d_out, 1e-12)[..., None],
                         _AXES[q.argmax(axis=-1)])
    return np.where(rel >= 0, 1.0, -1.0) * direction


def sphere_links(spec: RobotSpec) -> list[str]:
    """The links that carry arm spheres, in the spec's order."""
    carrying = {sp.frame for sp in arm_spheres(spec)}
    return [name for name in spec.arm_links if name in carrying]


class ArmSpheres:
    """The arm's spheres grouped by the link that carries them (`links`, in the spec's order)
    and the chassis box: `clearance(rotations, positions) -> [B]` [m], the smallest sphere-to-box
    distance (negative inside) for the links' poses in the base frame (one [B, 3, 3] rotation and
    one [B, 3] origin per link), however those poses were found."""

    def __init__(self, spec: RobotSpec):
        spheres = arm_spheres(spec)
        self.links = sphere_links(spec)
        self.centres = [np.array([sp.centre for sp in spheres if sp.frame == n])
                        for n in self.links]
        self.radii = np.array([sp.radius for n in self.links for sp in spheres if sp.frame == n])
        self.box = (np.asarray(spec.params.base_box_center, float),
                    np.asarray(spec.params.base_half_size, float))

    def clearance(self, rotations: list[np.ndarray], positions: list[np.ndarray]) -> np.ndarray:
        p = np.concatenate([pos[:, None, :] + np.einsum("bij,kj->bki", rot, centres)
                            for rot, pos, centres in zip(rotations, positions, self.centres)],
                           axis=1)
        return (box_distance(p, *self.box) - self.radii).min(axis=1)


class ArmSphereKinematics:
    """`clearance(arm_q [B, 6]) -> [B]` [m]: the smallest distance of any arm sphere to the
    chassis box (negative inside) for arm joint angles alone, e.g. a controller's arm targets.

    The spheres and the box both ride on the base, so the figure depends on the six arm joints
    only. The chain is Pinocchio's model of the arm with every other joint locked (the base at
    the origin, so its world frame is the base frame), composed for the whole batch at once in
    numpy. It equals the simulator's `Signals.arm_clearance` at the same arm angles.
    """

    def __init__(self, spec: RobotSpec, model: pin.Model | None = None):
        from .loaders import load_pinocchio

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
