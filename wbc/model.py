"""Pinocchio model, index maps and the per-step kinematic quantities the controller needs.

State convention (Pinocchio, free flyer): q [nq = 23] = base position (world) [m], base
quaternion (x, y, z, w), joints in URDF order, wheels as (cos, sin); v [nv = 20] = base linear
velocity (body frame) [m/s], base angular velocity (body frame) [rad/s], joint rates [rad/s].

Frames used here:
- world: z up, ground plane z = 0.
- yaw frame: world axes turned by the base's yaw only.
- arm frame: yaw frame with origin at base origin + the arm mount offset taken in the yaw frame,
  p_arm = R_yaw^T (p_world - p_base) - mount (sim/layout.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robot_description import DEFAULT_SPEC, RobotSpec
from robot_description.loaders import load_pinocchio

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def yaw_of(R: np.ndarray) -> float:
    """Heading [rad] of a rotation matrix (angle of its x axis in the world xy plane)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Kinematics:
    """Quantities of one state, in the frames named (all numpy, SI units)."""

    R: np.ndarray  # base rotation, world <- body
    R_yaw: np.ndarray  # world <- yaw frame
    p_base: np.ndarray  # world [m]
    omega_world: np.ndarray  # base angular velocity, world [rad/s]
    roll: float  # [rad] about the yaw frame x axis
    roll_rate: float  # [rad/s]
    base_height: float  # [m] base origin above the axle line's ground points
    height_rate: float  # [m/s]
    axle: np.ndarray  # [2, 3] world positions of the wheel centres
    lean: float  # [rad] axle-midpoint -> body-CoM line from vertical, + leaning forwards
    lean_rate: float  # [rad/s] from the gyro and joint rates (independent of base velocity)
    forward_speed: float  # [m/s] ground speed of the axle midpoint along the heading (the
    # pendulum's xdot; on a real robot, odometry fused with the IMU)
    rim_speed: np.ndarray  # [2] [m/s] left, right: r * absolute wheel rate about its axle
    hub_speed: np.ndarray  # [2] [m/s] left, right wheel centre along the heading; rim - hub = slip
    yaw_rate: float  # [rad/s] world z
    body_mass: float  # [kg] all but the wheels
    body_com_height: float  # [m] body CoM above the axle midpoint (pendulum length)
    body_pitch_inertia: float  # [kg m^2] about the body CoM, yaw-frame y axis
    yaw_inertia: float  # [kg m^2] whole robot about the vertical through its CoM
    track: float  # [m] distance between the wheel centres


class RobotModel:
    """The Pinocchio model of the robot plus index maps; `update(q, v)` fills `self.data`."""

    def __init__(self, spec: RobotSpec = DEFAULT_SPEC, model: pin.Model | None = None):
        self.spec = spec
        self.model = model if model is not None else load_pinocchio(spec=spec)
        self.data = self.model.createData()
        m = self.model
        self.nq, self.nv = m.nq, m.nv

        def vidx(names):
            return np.array([m.idx_vs[m.getJointId(n)] for n in names], dtype=int)

        def qidx(names):
            return np.array([m.idx_qs[m.getJointId(n)] for n in names], dtype=int)

        self.leg_v = vidx(spec.leg_joints)
        self.leg_q = qidx(spec.leg_joints)
        self.wheel_v = vidx(spec.wheel_joints)
        self.wheel_q = qidx(spec.wheel_joints)  # cos slot; sin at +1
        self.arm_v = vidx(spec.arm_joints)
        self.arm_q = qidx(spec.arm_joints)
        self.finger_v = vidx(spec.gripper_joints)
        self.finger_q = qidx(spec.gripper_joints)
        self.wheel_joint_ids = [m.getJointId(n) for n in spec.wheel_joints]
        self.tire_frames = [m.getFrameId(n) for n in spec.wheel_links]
        self.grasp_frame = m.getFrameId(spec.gripper_frame)
        self.base_frame = m.getFrameId("base")
        self.wheel_radius = spec.params.wheel_radius
        self.arm_mount = np.array(spec.params.arm_mount_xyz)
        # masses and wheel inertias straight from the model (not hand-typed)
        self.total_mass = float(sum(i.mass for i in m.inertias))
        wheel_inertias = [m.inertias[j] for j in self.wheel_joint_ids]
        self.wheel_mass = float(sum(i.mass for i in wheel_inertias))
        self.wheel_inertias = wheel_inertias
        self._wheel_inertia_local = [i.inertia.copy() for i in wheel_inertias]  # joint frame
        self._wheel_masses = [float(i.mass) for i in wheel_inertias]
        self.wheel_spin_inertia = float(sum(i.inertia[2, 2] for i in wheel_inertias))  # joint z
        self.wheel_armature = float(sum(m.armature[v] for v in self.wheel_v))
        # passive joint damping of the MJCF (the spec is the source of both model files)
        self.damping = np.zeros(self.nv)
        for j in spec.joints:
            self.damping[m.idx_vs[m.getJointId(j.name)]] = j.damping
        lo, hi = m.lowerPositionLimit, m.upperPositionLimit
        self.leg_q_lo, self.leg_q_hi = lo[self.leg_q].copy(), hi[self.leg_q].copy()
        self.arm_q_lo, self.arm_q_hi = lo[self.arm_q].copy(), hi[self.arm_q].copy()
        self.leg_effort = np.array(spec.efforts(spec.leg_joints))
        self.arm_effort = np.array(spec.efforts(spec.arm_joints))
        self.arm_velocity = np.array([spec.joint(n).velocity for n in spec.arm_joints])
        self.leg_velocity = np.array([spec.joint(n).velocity for n in spec.leg_joints])
        grasp = m.frames[self.grasp_frame]
        self._payload_joint = grasp.parentJoint
        self._payload_lever = grasp.placement.translation.copy()  # in that joint's frame
        self._payload_link = m.inertias[self._payload_joint].copy()
        self._bare_mass = self.total_mass
        self.payload = 0.0  # [kg]

    def set_payload(self, mass: float) -> None:
        """Carry a point mass [kg] at the grasp point (0: the bare robot); the next `update`
        sees it in the centre of mass, inertias and dynamics."""
        if not np.isfinite(mass) or mass < 0:
            raise ValueError(f"payload mass must be finite and >= 0, got {mass}")
        if mass == self.payload:
            return
        point = pin.Inertia(float(mass), self._payload_lever, np.zeros((3, 3)))
        self.model.inertias[self._payload_joint] = self._payload_link + point
        self.total_mass = self._bare_mass + float(mass)
        self.payload = float(mass)

    # ---- configuration helpers --------------------------------------------------------------
    def neutral_stance(self, base_height: float | None = None) -> np.ndarray:
        """Nominal stance configuration (level, yaw 0) from the spec's nominal joints."""
        q = pin.neutral(self.model)
        for name, val in self.spec.nominal.items():
            jid = self.model.getJointId(name)
            iq = self.model.idx_qs[jid]
            if self.model.nqs[jid] == 2:
                q[iq], q[iq + 1] = np.cos(val), np.sin(val)
            else:
                q[iq] = val
        q[2] = self.spec.stance_base_height() if base_height is None else base_height
        return q

    def leg_posture_for_height(self, height: float, q_nominal_leg: np.ndarray) -> np.ndarray:
        """Hip and knee [rad] giving base height `height` [m] on level ground.

        Keeps the knee-to-hip ratio of the nominal crouch's wheel x offset: solves the planar
        two-link leg so the axle sits at the nominal horizontal offset below the hip.
        """
        p = self.spec.params
        l1, l2 = p.thigh_length, p.shank_length
        hip0, knee0 = q_nominal_leg[0], q_nominal_leg[1]
        x_off = -l1 * np.sin(hip0) - l2 * np.sin(hip0 + knee0)  # axle x relative to hip
        drop = height + p.hip_xyz[2] - p.wheel_radius
        d2 = x_off**2 + drop**2
        c = np.clip((d2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
        knee = -np.arccos(c)
        # thigh angle from vertical so that the chain ends at (x_off, -drop)
        phi = np.arctan2(-x_off, drop)  # angle of the hip->axle line, + backwards
        alpha = np.arctan2(l2 * np.sin(-knee), l1 + l2 * np.cos(knee))
        hip = phi + alpha
        leg = np.array([hip, knee, hip, knee])
        return np.clip(leg, self.leg_q_lo, self.leg_q_hi)

    def base_height_of(self, q: np.ndarray) -> float:
        """[m] base origin above the axle line's ground points for configuration q (forward
        kinematics only; `update` gives the same as Kinematics.base_height)."""
        pin.forwardKinematics(self.model, self.data, q)
        jl, jr = self.wheel_joint_ids
        mid = 0.5 * (self.data.oMi[jl].translation[2] + self.data.oMi[jr].translation[2])
        return float(self.data.oMi[1].translation[2] - mid + self.wheel_radius)

    # ---- per-step kinematics ------------------------------------------------------------------
    def update(self, q: np.ndarray, v: np.ndarray) -> Kinematics:
        """Run the kinematics and dynamics terms for (q, v); fills self.data.

        One `computeAllTerms` pass gives M (upper triangle), nle, joint Jacobians, the
        zero-acceleration (drift) joint accelerations, the CoM and the centroidal inertia.
        Scalars go through `math` and 3-vectors are few: at this size each numpy call costs
        more than its arithmetic, and this runs once per world and control step.
        """
        m, d = self.model, self.data
        pin.computeAllTerms(m, d, q, v)
        base = d.oMi[1]  # the free flyer's joint frame is the base frame
        R, p_base = base.rotation, base.translation
        (r00, _, _), (r10, _, _), (r20, r21, r22) = R.tolist()
        n = math.hypot(r00, r10)
        cy, sy = (r00 / n, r10 / n) if n > 1e-9 else (1.0, 0.0)
        R_yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        omega_world = R @ v[3:6]
        jl, jr = self.wheel_joint_ids
        Ml, Mr = d.oMi[jl], d.oMi[jr]
        Rl, Rr = Ml.rotation, Mr.rotation
        axle = np.array([Ml.translation, Mr.translation])  # [2, 3] wheel centres, world
        vl, vr = pin.getVelocity(m, d, jl, LWA), pin.getVelocity(m, d, jr, LWA)
        rw = self.wheel_radius
        rim = np.array([rw * float(vl.angular @ Rl[:, 2]), rw * float(vr.angular @ Rr[:, 2])])
        (lx, ly, lz), (rx, ry, rz) = axle.tolist()
        (vlx, vly, vlz), (vrx, vry, vrz) = vl.linear.tolist(), vr.linear.tolist()
        hub = np.array([cy * vlx + sy * vly, cy * vrx + sy * vry])
        mid = (0.5 * (lx + rx), 0.5 * (ly + ry), 0.5 * (lz + rz))
        vmid = (0.5 * (vlx + vrx), 0.5 * (vly + vry), 0.5 * (vlz + vrz))
        mw, mt = self.wheel_mass, self.total_mass
        Mb = mt - mw
        c = d.com[0].tolist()
        # body CoM (wheel masses sit on the axles, equal masses) and its velocity
        cb = [(mt * ci - mw * mi) / Mb for ci, mi in zip(c, mid)]
        vcb = [(hi - mw * vi) / Mb for hi, vi in zip(d.hg.linear.tolist(), vmid)]
        rel = [a - b for a, b in zip(cb, mid)]  # world; its yaw-frame x is along the heading
        vrel = [a - b for a, b in zip(vcb, vmid)]
        dx, dz = cy * rel[0] + sy * rel[1], rel[2]
        vdx, vdz = cy * vrel[0] + sy * vrel[1], vrel[2]
        r2 = dx * dx + dz * dz
        # pitch inertia of the body (all but the wheels) about its CoM, yaw-frame y axis
        # e = (-sy, cy, 0)
        Ig = d.Ig.inertia  # world axes, about the total CoM
        (g00, g01, _), (_, g11, _), (_, _, g22) = Ig.tolist()
        I_yy = sy * sy * g00 - 2.0 * sy * cy * g01 + cy * cy * g11
        e = R_yaw[:, 1]
        for I_w, m_w, Rw, (px, py, pz) in ((self._wheel_inertia_local[0], self._wheel_masses[0],
                                             Rl, (lx, ly, lz)),
                                            (self._wheel_inertia_local[1], self._wheel_masses[1],
                                             Rr, (rx, ry, rz))):
            ew = e @ Rw
            ex_, ey_, ez_ = px - c[0], py - c[1], pz - c[2]
            re = -sy * ex_ + cy * ey_
            I_yy -= float(ew @ I_w @ ew) + m_w * (ex_ * ex_ + ey_ * ey_ + ez_ * ez_ - re * re)
        sx_, sy_, sz_ = cb[0] - c[0], cb[1] - c[1], cb[2] - c[2]
        se = -sy * sx_ + cy * sy_
        I_yy -= Mb * (sx_ * sx_ + sy_ * sy_ + sz_ * sz_ - se * se)  # about the body CoM
        ow = omega_world.tolist()
        vz_base = float(R[2] @ v[0:3])
        return Kinematics(
            R=R, R_yaw=R_yaw, p_base=p_base, omega_world=omega_world,
            # roll about the heading: R_yaw^T R has R's last row, the yaw turns only x and y
            roll=math.atan2(r21, r22), roll_rate=cy * ow[0] + sy * ow[1],
            base_height=float(p_base[2]) - mid[2] + rw,
            height_rate=vz_base - vmid[2], axle=axle, lean=math.atan2(dx, dz),
            lean_rate=(dz * vdx - dx * vdz) / r2,
            forward_speed=cy * vmid[0] + sy * vmid[1], rim_speed=rim, hub_speed=hub,
            yaw_rate=ow[2],
            body_mass=Mb, body_com_height=math.sqrt(r2), body_pitch_inertia=I_yy,
            yaw_inertia=g22, track=math.sqrt((lx - rx) ** 2 + (ly - ry) ** 2 + (lz - rz) ** 2))

    def gripper_in_arm_frame(self, kin: Kinematics, data: pin.Data | None = None):
        """Grasp point [m] and rotation in the arm frame (needs frame placements in `data`)."""
        d = data if data is not None else self.data
        oMg = d.oMf[self.grasp_frame]
        p = kin.R_yaw.T @ (oMg.translation - kin.p_base) - self.arm_mount
        return p, kin.R_yaw.T @ oMg.rotation
