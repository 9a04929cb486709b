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

import numpy as np
import pinocchio as pin

from wlm.robot_description.collision_spheres import arm_spheres, box_distance, box_normal

from .config import WbcConfig
from .model import RobotModel

# a row that does not constrain bounds one joint's step [rad] (or a sphere's approach [m]) by
# this, far beyond what one control step can move (rather than a zero row with 1e20 bounds,
# which a QP solver's scaling handles poorly)
SLACK_BOUND = 1.0


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """Consecutive indices as a slice (a view where numpy would copy)."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[-1] + 1)):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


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
        self._groups = [(m.getFrameId(f), _as_slice(np.flatnonzero([s.frame == f
                                                                     for s in self.spheres])),
                         np.array([s.centre for s in self.spheres if s.frame == f]))
                        for f in frames]
        self.radius = np.array([s.radius for s in self.spheres])
        self.base_joint = 1  # the free flyer: the chassis box lives in its frame
        self.distance = np.full(len(self.spheres), np.inf)  # [m] surface to box, last call
        self.live = np.zeros(len(self.spheres), dtype=bool)  # rows that constrain, last call
        K, n_arm = len(self.spheres), len(rm.arm_v)
        # rows while nothing is near: each a slack bound on one joint (read only: handed out)
        self._C_slack = np.eye(n_arm)[np.arange(K) % n_arm]
        self._lo_slack, self._hi_slack = np.full(K, -SLACK_BOUND), np.full(K, SLACK_BOUND)
        for a in (self._C_slack, self._lo_slack, self._hi_slack):
            a.flags.writeable = False

    @property
    def n_rows(self) -> int:
        return len(self.spheres)

    def placements(self, data: pin.Data):
        """(rotations [G, 3, 3] and origins [G, 3] of the sphere-carrying frames, base rotation
        and origin), world, from the frame placements `data` holds."""
        Rf = np.array([data.oMf[fid].rotation for fid, _, _ in self._groups])
        tf = np.array([data.oMf[fid].translation for fid, _, _ in self._groups])
        oMb = data.oMi[self.base_joint]
        return Rf, tf, oMb.rotation, oMb.translation

    def distances(self, data: pin.Data):
        """(d [K] [m] from each sphere's surface to the chassis box, centres [K, 3] in the base
        frame, sphere offsets from their frames [K, 3] in world axes) for the configuration
        whose frame placements `data` holds."""
        d, p_base, offsets = self.distances_batch(*(np.asarray(a)[None]
                                                    for a in self.placements(data)))
        return d[0], p_base[0], offsets[0]

    def distances_batch(self, Rf, tf, Rb, pb):
        """`distances` of a batch of worlds from their `placements` (each with a leading world
        axis): d [B, K], centres [B, K, 3] (base frame), offsets [B, K, 3] (world axes)."""
        B, K = len(Rb), self.n_rows
        offsets = np.empty((B, K, 3))  # sphere centre - frame origin, world axes
        origin = np.empty((B, K, 3))  # the carrying frame's origin - the base's, world axes
        for g, (_, rows, centres) in enumerate(self._groups):
            offsets[:, rows] = centres @ np.swapaxes(Rf[:, g], 1, 2)
            origin[:, rows] = (tf[:, g] - pb)[:, None]
        p_base = (offsets + origin) @ Rb
        d = box_distance(p_base, self.box_centre, self.box_half)
        return d - self.radius, p_base, offsets

    def rows(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C [K, n_arm], l [K], u [K]) for the configuration whose frames and joint Jacobians
        `data` holds (after computeJointJacobians and updateFramePlacements); inactive rows are
        slack bounds on single joints."""
        return self.rows_from(data, *self.distances(data))

    def rows_from(self, data: pin.Data, d: np.ndarray, p_base: np.ndarray,
                  offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`rows` from the `distances` of the configuration `data` holds."""
        cfg, rm = self.cfg, self.rm
        Rb = data.oMi[self.base_joint].rotation
        K = self.n_rows
        self.distance = d
        live = self.live = d < cfg.chassis_clearance + cfg.chassis_activation
        if not live.any():
            return self._C_slack, self._lo_slack, self._hi_slack
        n = box_normal(p_base, self.box_centre, self.box_half)  # outward, base frame
        C, lo, hi = self._C_slack.copy(), self._lo_slack.copy(), self._hi_slack.copy()
        for fid, rows, _ in self._groups:
            idx = np.arange(K)[rows][live[rows]]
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
