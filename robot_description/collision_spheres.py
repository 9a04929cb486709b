"""The arm's collision geometry as spheres, and the signed distance of points to a box.

Each arm geom of the robot spec (capsules, the palm box) is covered by spheres on the link that
carries it; the chassis is the base's box (`params.base_box_center`, `params.base_half_size`, base
frame). The WBC's arm IK keeps the spheres clear of the box (wbc.clearance) and the simulator
reports the same clearance for the learned policy's rewards (sim.mujoco_world), so both measure
one geometry. Plain numpy, so that writing the MJCF needs no Pinocchio; the clearance of arm joint
angles through Pinocchio's arm chain is `robot_description.arm_sphere_kinematics`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .spec import GROUP_ARM, RobotSpec


@dataclass(frozen=True)
class Sphere:
    frame: str  # link whose frame carries the sphere
    centre: np.ndarray  # [3] [m] in that frame
    radius: float  # [m]


def rpy_matrix(rpy) -> np.ndarray:
    """The rotation [3, 3] of URDF roll-pitch-yaw angles [rad]: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def arm_spheres(spec: RobotSpec, spacing: float = 0.05) -> list[Sphere]:
    """Spheres covering every arm geom of the spec except the arm's own base column (which
    stands on the chassis): capsules by spheres along their axis, boxes by one sphere per half
    of their longest side."""
    out = []
    for name in spec.arm_links[1:]:
        for g in spec.link(name).geoms:
            if g.group != GROUP_ARM:
                continue
            R = rpy_matrix(g.rpy)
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
