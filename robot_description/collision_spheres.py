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


def box_distance(p: np.ndarray, centre: np.ndarray, half: np.ndarray):
    """Signed distance [m] from points p [..., 3] to an axis-aligned box (negative inside) and
    the unit direction [..., 3] in which it grows fastest."""
    rel = np.asarray(p, float) - centre
    q = np.abs(rel) - half
    outside = np.maximum(q, 0.0)
    d_out = np.linalg.norm(outside, axis=-1)
    k = np.argmax(q, axis=-1)
    n_in = np.where(np.arange(3) == k[..., None], np.where(rel >= 0, 1.0, -1.0), 0.0)
    n_out = np.sign(rel) * outside / np.maximum(d_out, 1e-12)[..., None]
    is_out = d_out > 0
    d = np.where(is_out, d_out, np.take_along_axis(q, k[..., None], -1)[..., 0])
    return d, np.where(is_out[..., None], n_out, n_in)


def sphere_links(spec: RobotSpec) -> list[str]:
    """The links that carry arm spheres, in the spec's order."""
    carrying = {sp.frame for sp in arm_spheres(spec)}
    return [name for name in spec.arm_links if name in carrying]
