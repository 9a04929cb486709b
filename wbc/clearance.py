"""Arm-chassis clearance for the arm IK: keep the arm's collision spheres outside the base box.

The arm IK knows nothing of the body it is mounted on; a target low and close in front (or a base
pitched towards the gripper) lets it fold the palm into the chassis, and the arm's PD then
presses on it (the paper's C_force; past 50 N the protocol counts a fall). Here each arm geom of
the robot description (capsules, the palm box) is covered by spheres, and every IK step gets
one linear row per sphere, a velocity damper on its distance d to the chassis box [m]:

    n^T J dq >= -gain * (d - clearance)        (active when d < clearance + activation)

with n the box's outward normal at the nearest point and J the sphere centre's Jacobian in the
base frame. Both the arm and the box ride on the base, so the rows depend on the arm joints only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robot_description import RobotSpec
from robot_description.spec import GROUP_ARM

from .config import WbcConfig
from .model import RobotModel

# a row that does not constrain bounds one joint's step [rad] (or a sphere's approach [m]) by
# this, far beyond what one control step can move (rather than a zero row with 1e20 bounds,
# which a QP solver's scaling handles poorly)
SLACK_BOUND = 1.0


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


class ChassisClearance:
    """Linear rows `C dq >= l` that keep the arm's spheres clear of the chassis box."""

    def __init__(self, cfg: WbcConfig, rm: RobotModel):
        self.cfg, self.rm = cfg, rm
        p = rm.spec.params
        self.box_centre = np.asarray(p.base_box_center, float)
        self.box_half = np.asarray(p.base_half_size, float)
        self.spheres = arm_spheres(rm.spec)
        m = rm.model
        # spheres grouped by the frame that carries them (a few frames, many spheres)
        frames = sorted({s.frame for s in self.spheres})
        self._groups = [(m.getFrameId(f), np.flatnonzero([s.frame == f for s in self.spheres]),
                         np.array([s.centre for s in self.spheres if s.frame == f]))
                        for f in frames]
        self.radius = np.array([s.radius for s in self.spheres])
        self.base_joint = 1  # the free flyer: the chassis box lives in its frame
        self.distance = np.full(len(self.spheres), np.inf)  # [m] surface to box, last call
        self.live = np.zeros(len(self.spheres), dtype=bool)  # rows that constrain, last call

    @property
    def n_rows(self) -> int:
        return len(self.spheres)

    def distances(self, data: pin.Data):
        """(d [K] [m] from each sphere's surface to the chassis box, outward normals [K, 3] in the
        base frame, sphere offsets from their frames [K, 3] in world axes) for the configuration
        whose frame placements `data` holds."""
        oMb = data.oMi[self.base_joint]
        Rb, pb = oMb.rotation, oMb.translation
        K = self.n_rows
        offsets = np.empty((K, 3))  # sphere centre - frame origin, world axes
        p_base = np.empty((K, 3))
        for fid, idx, centres in self._groups:
            oMf = data.oMf[fid]
            offsets[idx] = centres @ oMf.rotation.T
            p_base[idx] = (oMf.translation + offsets[idx] - pb) @ Rb
        d, n = box_distance(p_base, self.box_centre, self.box_half)
        return d - self.radius, n, offsets

    def rows(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C [K, n_arm], l [K], u [K]) for the configuration whose frames and joint Jacobians
        `data` holds (after computeJointJacobians and updateFramePlacements); inactive rows are
        slack bounds on single joints."""
        cfg, rm = self.cfg, self.rm
        Rb = data.oMi[self.base_joint].rotation
        d, n, offsets = self.distances(data)
        self.distance = d
        K = self.n_rows
        n_arm = len(rm.arm_v)
        C = np.eye(n_arm)[np.arange(K) % n_arm]
        lo, hi = np.full(K, -SLACK_BOUND), np.full(K, SLACK_BOUND)
        live = self.live = d < cfg.chassis_clearance + cfg.chassis_activation
        if not live.any():
            return C, lo, hi
        for fid, idx, _ in self._groups:
            idx = idx[live[idx]]
            if len(idx) == 0:
                continue
            J = pin.getFrameJacobian(rm.model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            Jv, Jw = J[:3][:, rm.arm_v], J[3:][:, rm.arm_v]
            for i in idx:
                # the centre moves with the frame's linear and angular velocity; the base's own
                # motion drops out of the distance (the box rides on it): arm columns only
                J_point = Jv - pin.skew(offsets[i]) @ Jw
                C[i] = (n[i] @ Rb.T) @ J_point
        lo[live] = np.minimum(-cfg.chassis_gain * (d[live] - cfg.chassis_clearance),
                              cfg.chassis_push_max)
        return C, lo, hi
