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

from dataclasses import dataclass, fields

import numpy as np
import pinocchio as pin

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.loaders import load_pinocchio

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def yaw_of(R: np.ndarray) -> float:
    """Heading [rad] of a rotation matrix (angle of its x axis in the world xy plane)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Kinematics:
    """Quantities of one state, in the frames named (all numpy, SI units); for a batch of worlds
    (`RobotModel.update_batch`) every field has a leading world axis."""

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

    def world(self, i: int) -> "Kinematics":
        """World i of a batch (fields with a leading world axis)."""
        return Kinematics(*(getattr(self, f.name)[i] for f in fields(self)))

    def take(self, idx: np.ndarray) -> "Kinematics":
        """The worlds idx of a batch."""
        return Kinematics(*(getattr(self, f.name)[idx] for f in fields(self)))

    def as_batch(self) -> "Kinematics":
        """The same state as a batch of one world."""
        return Kinematics(*(np.asarray(getattr(self, f.name))[None] for f in fields(self)))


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
        self._wheel_inertia_local = np.array([i.inertia for i in wheel_inertias])  # joint frames
        self._wheel_masses = np.array([float(i.mass) for i in wheel_inertias])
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
        """Run the kinematics and dynamics terms for (q, v); fills self.data."""
        return RobotModel.update_batch([self], np.asarray(q)[None], np.asarray(v)[None]).world(0)

    @staticmethod
    def update_batch(models: list["RobotModel"], q: np.ndarray, v: np.ndarray) -> Kinematics:
        """`update` of a batch of worlds, each model (its own payload) on its row of q [B, nq],
        v [B, nv]; the Kinematics' fields get a leading world axis.

        One `computeAllTerms` pass per world gives M (upper triangle), nle, joint Jacobians,
        the zero-acceleration (drift) joint accelerations, the CoM and the centroidal inertia;
        the pendulum figures are then formed for the whole batch at once.
        """
        rm, B = models[0], len(models)
        jl, jr = rm.wheel_joint_ids
        R, p_base = np.empty((B, 3, 3)), np.empty((B, 3))
        R_wheel, axle = np.empty((B, 2, 3, 3)), np.empty((B, 2, 3))
        v_lin, v_ang = np.empty((B, 2, 3)), np.empty((B, 2, 3))  # wheel centres, world
        c, hg, Ig = np.empty((B, 3)), np.empty((B, 3)), np.empty((B, 3, 3))
        mt = np.empty(B)
        for i, model in enumerate(models):
            m, d = model.model, model.data
            pin.computeAllTerms(m, d, q[i], v[i])
            base = d.oMi[1]  # the free flyer's joint frame is the base frame
            R[i], p_base[i] = base.rotation, base.translation
            for k, jid in enumerate((jl, jr)):
                M_k = d.oMi[jid]
                R_wheel[i, k], axle[i, k] = M_k.rotation, M_k.translation
                vel = pin.getVelocity(m, d, jid, LWA)
                v_lin[i, k], v_ang[i, k] = vel.linear, vel.angular
            c[i], hg[i], Ig[i] = d.com[0], d.hg.linear, d.Ig.inertia
            mt[i] = model.total_mass
        n = np.hypot(R[:, 0, 0], R[:, 1, 0])
        level = n > 1e-9
        cy = np.where(level, R[:, 0, 0] / np.where(level, n, 1.0), 1.0)
        sy = np.where(level, R[:, 1, 0] / np.where(level, n, 1.0), 0.0)
        R_yaw = np.zeros((B, 3, 3))
        R_yaw[:, 0, 0], R_yaw[:, 0, 1], R_yaw[:, 1, 0], R_yaw[:, 1, 1] = cy, -sy, sy, cy
        R_yaw[:, 2, 2] = 1.0
        omega_world = (R @ v[:, 3:6, None])[..., 0]
        rw = rm.wheel_radius
        rim = rw * (v_ang * R_wheel[..., 2]).sum(axis=2)
        hub = v_lin[..., 0] * cy[:, None] + v_lin[..., 1] * sy[:, None]
        mid, vmid = axle.mean(axis=1), v_lin.mean(axis=1)
        mw = rm.wheel_mass
        Mb = mt - mw
        # body CoM (wheel masses sit on the axles, equal masses) and its velocity
        cb = (mt[:, None] * c - mw * mid) / Mb[:, None]
        rel = cb - mid  # world; its yaw-frame x is along the heading
        vrel = (hg - mw * vmid) / Mb[:, None] - vmid
        dx, dz = cy * rel[:, 0] + sy * rel[:, 1], rel[:, 2]
        vdx, vdz = cy * vrel[:, 0] + sy * vrel[:, 1], vrel[:, 2]
        r2 = dx * dx + dz * dz
        # pitch inertia of the body (all but the wheels) about its CoM, yaw-frame y axis
        e = R_yaw[:, :, 1]
        I_yy = (e[:, None] @ Ig @ e[..., None])[:, 0, 0]
        ew = (e[:, None, None] @ R_wheel)[:, :, 0]
        r = axle - c[:, None]
        re = (r * e[:, None]).sum(axis=2)
        I_yy -= (((ew[..., None, :] @ rm._wheel_inertia_local)[..., 0, :] * ew).sum(axis=(1, 2))
                 + (rm._wheel_masses * ((r * r).sum(axis=2) - re * re)).sum(axis=1))
        s_ = cb - c
        se = (s_ * e).sum(axis=1)
        I_yy -= Mb * ((s_ * s_).sum(axis=1) - se * se)  # about the body CoM
        track = axle[:, 0] - axle[:, 1]
        return Kinematics(
            R=R, R_yaw=R_yaw, p_base=p_base, omega_world=omega_world,
            # roll about the heading: R_yaw^T R has R's last row, the yaw turns only x and y
            roll=np.arctan2(R[:, 2, 1], R[:, 2, 2]),
            roll_rate=cy * omega_world[:, 0] + sy * omega_world[:, 1],
            base_height=p_base[:, 2] - mid[:, 2] + rw,
            height_rate=(R[:, 2] * v[:, 0:3]).sum(axis=1) - vmid[:, 2], axle=axle,
            lean=np.arctan2(dx, dz), lean_rate=(dz * vdx - dx * vdz) / r2,
            forward_speed=cy * vmid[:, 0] + sy * vmid[:, 1], rim_speed=rim, hub_speed=hub,
            yaw_rate=omega_world[:, 2], body_mass=Mb, body_com_height=np.sqrt(r2),
            body_pitch_inertia=I_yy, yaw_inertia=Ig[:, 2, 2],
            track=np.sqrt((track * track).sum(axis=1)))

    def gripper_in_arm_frame(self, kin: Kinematics, data: pin.Data | None = None):
        """Grasp point [m] and rotation in the arm frame (needs frame placements in `data`)."""
        d = data if data is not None else self.data
        oMg = d.oMf[self.grasp_frame]
        p = kin.R_yaw.T @ (oMg.translation - kin.p_base) - self.arm_mount
        return p, kin.R_yaw.T @ oMg.rotation
