"""The robot's single source of truth: figures in, a kinematic tree out.

`RobotParams` holds the physical figures (docs/design.md: the paper's wheel-legged base and an
AIRBOT-Play-like arm). `build_spec` turns them into a `RobotSpec`: a tree of links, joints, inertias
and collision geometry from which `urdf.py` and `mjcf.py` write the two model files.

Conventions (both model files follow them, and `state_mapping.py` relies on them):
- base frame: x forward, y left, z up; the free-flyer sits at the base frame origin.
- every joint frame coincides with its child link frame; revolute axes are given in that frame.
- legs point down (-z) at q = 0; a positive hip angle swings the thigh backwards, a negative knee
  angle swings the shank forwards (hip 0.88, knee -1.54 is the nominal crouch).
- wheel joints rotate about their frame's z axis (placo's WheelTask convention), the frame being
  turned by rpy (-pi/2, 0, 0) so that z points along the base's +y; positive wheel speed therefore
  rolls the robot forwards: forward speed is +omega * r.
- at q = 0 the upper arm points forwards, level; j2 and j3 turn about +y of their (pitched)
  frames, so j2 = -pi/2 stands the upper arm upright, more negative j2 leans it back, and positive
  j3 folds the forearm down towards the upper arm.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

Vec3 = tuple[float, float, float]

# Collision groups: which geoms collide with what (see mjcf.py for the bit masks).
GROUP_CHASSIS = "chassis"  # base, thighs, shanks: touch the ground only
GROUP_WHEEL = "wheel"  # wheels: rolling contact with the ground
GROUP_ARM = "arm"  # arm links: touch the ground and the chassis (constraint C_force)
GROUP_FINGER = "finger"  # gripper fingers: touch objects and the ground


@dataclass(frozen=True)
class Inertial:
    mass: float  # [kg]
    com: Vec3  # [m] in the link frame
    inertia_diag: Vec3  # [kg m^2] principal moments about the CoM, axes of the link frame


@dataclass(frozen=True)
class Geom:
    name: str
    kind: str  # "box" (half sizes), "capsule" (radius, half length), "cylinder" (radius, half length)
    size: tuple[float, ...]
    pos: Vec3 = (0.0, 0.0, 0.0)  # [m] in the link frame
    rpy: Vec3 = (0.0, 0.0, 0.0)  # [rad]; capsule and cylinder axes run along the geom's z
    group: str = GROUP_CHASSIS
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.65, 1.0)


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # "revolute", "continuous" or "prismatic"
    axis: Vec3
    lower: float = -math.inf  # [rad] or [m]
    upper: float = math.inf
    effort: float = 0.0  # [Nm] or [N] motor limit
    velocity: float = 0.0  # [rad/s] or [m/s] motor limit
    damping: float = 0.0  # [Nm s/rad] passive, as the motor driver gives at kHz rates
    armature: float = 0.0  # [kg m^2] reflected rotor inertia


@dataclass(frozen=True)
class Link:
    name: str
    parent: str | None  # None for the floating base
    joint: Joint | None  # None: welded to the parent (URDF fixed joint)
    origin_xyz: Vec3 = (0.0, 0.0, 0.0)  # [m] joint frame in the parent link frame
    origin_rpy: Vec3 = (0.0, 0.0, 0.0)  # [rad]
    inertial: Inertial | None = None  # None: a massless marker frame (site in MJCF)
    geoms: tuple[Geom, ...] = ()


@dataclass(frozen=True)
class RobotParams:
    """Physical figures of the arm-equipped wheel-legged robot (docs/design.md)."""

    # Base (chassis body)
    base_mass: float = 4.67
    base_com: Vec3 = (0.019, 0.0006, 0.060)
    base_half_size: Vec3 = (0.13, 0.10, 0.045)
    base_box_center: Vec3 = (0.019, 0.0, 0.027)  # top face at z = 0.072, where the arm sits
    # Legs
    hip_xyz: Vec3 = (0.017, 0.134, 0.061)  # left; the right one mirrors y
    hip_range: tuple[float, float] = (-0.654, 2.225)
    knee_range: tuple[float, float] = (-2.243, 0.0)
    thigh_length: float = 0.21
    thigh_mass: float = 1.33
    shank_length: float = 0.18
    shank_mass: float = 0.94
    wheel_offset_y: float = 0.035  # wheel plane outboard of the shank [m]
    wheel_mass: float = 0.446
    wheel_radius: float = 0.08
    wheel_width: float = 0.04
    wheel_izz: float = 0.00143
    leg_effort: float = 35.0
    leg_velocity: float = 20.0
    leg_damping: float = 1.5  # docs/design.md: a 50 Hz torque loop needs it
    leg_armature: float = 0.01
    wheel_damping: float = 0.0
    wheel_armature: float = 0.005
    # Arm (AIRBOT Play-like)
    arm_mount_xyz: Vec3 = (0.018, 0.0, 0.072)
    arm_base_mass: float = 0.777
    j1_height: float = 0.117
    upper_arm_length: float = 0.270
    forearm_length: float = 0.290
    forearm_roll_offset: float = 0.10  # j4 along the forearm from the elbow [m]
    wrist_roll_offset: float = 0.06  # j6 beyond j5 [m]
    wrist_to_grasp: float = 0.236  # j5 to the grasp centre [m]
    arm_link_masses: tuple[float, ...] = (0.546, 0.646, 0.268, 0.349, 0.361, 0.539)
    arm_ranges: tuple[tuple[float, float], ...] = (
        (-3.151, 2.089),
        (-2.963, 0.181),
        (-0.094, 3.161),
        (-3.012, 3.012),
        (-1.859, 1.859),
        (-3.017, 3.017),
    )
    arm_effort: tuple[float, ...] = (24.0, 24.0, 24.0, 8.0, 8.0, 8.0)
    arm_velocity: tuple[float, ...] = (3.14, 3.14, 3.14, 6.28, 6.28, 6.28)
    arm_damping: float = 0.1
    arm_armature: tuple[float, ...] = (0.01, 0.01, 0.01, 0.005, 0.005, 0.005)
    # Gripper
    finger_mass: float = 0.06
    finger_stroke: float = 0.04
    finger_effort: float = 20.0
    finger_offset: float = 0.12  # along link6 from j6 [m]
    # Nominal stance (docs/design.md) and arm ready pose
    stance_hip: float = 0.88
    stance_knee: float = -1.54
    arm_ready: tuple[float, ...] = (0.0, -2.264, 2.195, 0.0, 1.04, 0.0)  # grasp at the test box centre
    base_height_target: float = 0.25


def _by_name(items, name: str, kind: str):
    """The item of `items` called `name`; a KeyError lists the names there are."""
    for item in items:
        if item.name == name:
            return item
    raise KeyError(f"unknown {kind} {name!r}; the robot's {kind}s are: "
                   f"{', '.join(i.name for i in items)}")


@dataclass(frozen=True)
class RobotSpec:
    params: RobotParams
    links: tuple[Link, ...]
    leg_joints: tuple[str, ...]  # l_hip, l_knee, r_hip, r_knee
    wheel_joints: tuple[str, ...]  # l_wheel, r_wheel
    arm_joints: tuple[str, ...]  # arm_j1 .. arm_j6
    gripper_joints: tuple[str, ...]  # finger_l, finger_r
    contact_frames: tuple[str, ...]  # wheel ground points, fixed to the shanks
    wheel_links: tuple[str, ...]
    arm_links: tuple[str, ...]  # bodies whose contacts count in C_force (not the fingers)
    gripper_frame: str
    imu_frame: str
    nominal: dict[str, float] = field(default_factory=dict)  # joint -> nominal position

    # ---- queries -------------------------------------------------------------------------
    @property
    def joints(self) -> tuple[Joint, ...]:
        return tuple(link.joint for link in self.links if link.joint is not None)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def groups(self) -> dict[str, tuple[str, ...]]:
        return {
            "leg": self.leg_joints,
            "wheel": self.wheel_joints,
            "arm": self.arm_joints,
            "gripper": self.gripper_joints,
        }

    def joint(self, name: str) -> Joint:
        return _by_name(self.joints, name, "joint")

    def link(self, name: str) -> Link:
        return _by_name(self.links, name, "link")

    def limits(self, names: tuple[str, ...] | list[str]) -> tuple[list[float], list[float]]:
        """Lower and upper position limits of the named joints."""
        js = [self.joint(n) for n in names]
        return [j.lower for j in js], [j.upper for j in js]

    def efforts(self, names: tuple[str, ...] | list[str]) -> list[float]:
        return [self.joint(n).effort for n in names]

    @property
    def total_mass(self) -> float:
        return sum(l.inertial.mass for l in self.links if l.inertial is not None)

    def stance_base_height(self) -> float:
        """Base-frame height [m] that puts the wheels on the ground in the nominal stance, level."""
        p = self.params
        hip, knee = self.nominal[self.leg_joints[0]], self.nominal[self.leg_joints[1]]
        drop = p.thigh_length * math.cos(hip) + p.shank_length * math.cos(hip + knee)
        return drop - p.hip_xyz[2] + p.wheel_radius

    def hash(self) -> str:
        """Stable digest of every figure; stored in datasets and checkpoints to catch mismatches."""
        blob = json.dumps(asdict(self), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ---- building the tree -----------------------------------------------------------------------
def _rod(mass: float, length: float, radius: float, com_z: float) -> Inertial:
    """A uniform rod along z from its frame origin (com at com_z)."""
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    return Inertial(mass, (0.0, 0.0, com_z), (transverse, transverse, 0.5 * mass * radius**2))


def _box(mass: float, half: Vec3, com: Vec3) -> Inertial:
    a, b, c = (2 * h for h in half)
    return Inertial(mass, com, (mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12,
                                mass * (a * a + b * b) / 12))


def _leg(p: RobotParams, side: str, sign: float) -> list[Link]:
    s = side[0]
    thigh_r, shank_r = 0.022, 0.018
    hip = Joint(f"{s}_hip", "revolute", (0.0, 1.0, 0.0), *p.hip_range, p.leg_effort,
                p.leg_velocity, p.leg_damping, p.leg_armature)
    knee = Joint(f"{s}_knee", "revolute", (0.0, 1.0, 0.0), *p.knee_range, p.leg_effort,
                 p.leg_velocity, p.leg_damping, p.leg_armature)
    wheel = Joint(f"{s}_wheel", "continuous", (0.0, 0.0, 1.0), effort=p.leg_effort,
                  velocity=p.leg_velocity, damping=p.wheel_damping, armature=p.wheel_armature)
    wheel_transverse = p.wheel_mass * (3 * p.wheel_radius**2 + p.wheel_width**2) / 12.0
    axle = (0.0, sign * p.wheel_offset_y, -p.shank_length)
    # Ground point under the axle in the nominal stance, expressed in the shank frame; the WBC
    # moves it to the true ground point every step.
    tilt = p.stance_hip + p.stance_knee
    ground = (axle[0] + p.wheel_radius * math.sin(tilt), axle[1],
              axle[2] - p.wheel_radius * math.cos(tilt))
    return [
        Link(f"{s}_thigh", "base", hip, (p.hip_xyz[0], sign * p.hip_xyz[1], p.hip_xyz[2]),
             inertial=_rod(p.thigh_mass, p.thigh_length, thigh_r, -p.thigh_length / 2),
             geoms=(Geom(f"{s}_thigh_geom", "capsule", (thigh_r, p.thigh_length / 2),
                         (0.0, 0.0, -p.thigh_length / 2)),)),
        Link(f"{s}_shank", f"{s}_thigh", knee, (0.0, 0.0, -p.thigh_length),
             inertial=_rod(p.shank_mass, p.shank_length, shank_r, -p.shank_length / 2),
             geoms=(Geom(f"{s}_shank_geom", "capsule", (shank_r, p.shank_length / 2),
                         (0.0, 0.0, -p.shank_length / 2)),)),
        Link(f"{s}_tire", f"{s}_shank", wheel, axle, (-math.pi / 2, 0.0, 0.0),
             inertial=Inertial(p.wheel_mass, (0.0, 0.0, 0.0),
                               (wheel_transverse, wheel_transverse, p.wheel_izz)),
             geoms=(Geom(f"{s}_tire_geom", "cylinder", (p.wheel_radius, p.wheel_width / 2),
                         group=GROUP_WHEEL, rgba=(0.15, 0.15, 0.15, 1.0)),)),
        Link(f"{s}_contact", f"{s}_shank", None, ground),
    ]


def _arm(p: RobotParams) -> list[Link]:
    zy = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0),
          (0.0, 0.0, 1.0))
    # joint k sits this far up (z) in the frame of link k-1
    offsets = (p.j1_height, 0.0, p.upper_arm_length, p.forearm_roll_offset,
               p.forearm_length - p.forearm_roll_offset, p.wrist_roll_offset)
    # each link's rod: (length, radius), from its joint upwards
    rods = ((0.05, 0.04), (p.upper_arm_length, 0.03), (p.forearm_roll_offset, 0.028),
            (p.forearm_length - p.forearm_roll_offset, 0.025), (p.wrist_roll_offset, 0.03),
            (p.wrist_to_grasp - p.wrist_roll_offset, 0.03))
    arm_rgba = (0.85, 0.85, 0.9, 1.0)
    links = [Link("arm_base", "base", None, p.arm_mount_xyz,
                  inertial=_rod(p.arm_base_mass, p.j1_height, 0.045, p.j1_height / 2),
                  geoms=(Geom("arm_base_geom", "cylinder", (0.045, p.j1_height / 2 - 0.005),
                              (0.0, 0.0, p.j1_height / 2), group=GROUP_ARM, rgba=arm_rgba),))]
    parent = "arm_base"
    for k in range(6):
        name = f"arm_link{k + 1}"
        length, radius = rods[k]
        if k == 5:  # wrist roll link carries the gripper palm; its CoM sits near the palm
            inertial = _rod(p.arm_link_masses[k], length * 0.6, radius, length * 0.4)
        else:
            inertial = _rod(p.arm_link_masses[k], length, radius, length / 2)
        geoms = ()
        if k in (1, 3):
            geoms = (Geom(f"{name}_geom", "capsule", (radius, length / 2 - radius),
                          (0.0, 0.0, length / 2), group=GROUP_ARM, rgba=arm_rgba),)
        elif k == 5:
            geoms = (Geom(f"{name}_geom", "box", (0.025, 0.05, 0.03),
                          (0.0, 0.0, p.finger_offset - 0.035), group=GROUP_ARM, rgba=arm_rgba),)
        joint = Joint(f"arm_j{k + 1}", "revolute", zy[k], *p.arm_ranges[k], p.arm_effort[k],
                      p.arm_velocity[k], p.arm_damping, p.arm_armature[k])
        # j2's frame is pitched by +pi/2 so that the upper arm points forwards at q = 0 and
        # j2 = -pi/2 stands it upright (the AIRBOT convention behind the joint ranges)
        rpy = (0.0, math.pi / 2, 0.0) if k == 1 else (0.0, 0.0, 0.0)
        links.append(Link(name, parent, joint, (0.0, 0.0, offsets[k]), rpy, inertial=inertial,
                          geoms=geoms))
        parent = name
    finger_len = p.wrist_to_grasp - p.wrist_roll_offset - p.finger_offset + 0.02
    for s, sign in (("l", 1.0), ("r", -1.0)):
        joint = Joint(f"finger_{s}", "prismatic", (0.0, sign, 0.0), 0.0, p.finger_stroke,
                      p.finger_effort, 0.2, 0.5, 0.0)
        half = (0.012, 0.006, finger_len / 2)
        links.append(Link(f"finger_{s}_link", "arm_link6", joint, (0.0, sign * 0.006, p.finger_offset),
                          inertial=_box(p.finger_mass, half, (0.0, 0.0, finger_len / 2)),
                          geoms=(Geom(f"finger_{s}_geom", "box", half, (0.0, 0.0, finger_len / 2),
                                      group=GROUP_FINGER, rgba=(0.3, 0.3, 0.35, 1.0)),)))
    links.append(Link("grasp_site", "arm_link6", None,
                      (0.0, 0.0, p.wrist_to_grasp - p.wrist_roll_offset)))
    return links


def build_spec(p: RobotParams | None = None) -> RobotSpec:
    p = p or RobotParams()
    base = Link("base", None, None,
                inertial=_box(p.base_mass, p.base_half_size, p.base_com),
                geoms=(Geom("base_geom", "box", p.base_half_size, p.base_box_center,
                            rgba=(0.25, 0.45, 0.8, 1.0)),))
    imu = Link("imu", "base", None, (p.base_com[0], 0.0, p.base_com[2]))
    links = [base, imu, *_leg(p, "left", 1.0), *_leg(p, "right", -1.0), *_arm(p)]
    leg = ("l_hip", "l_knee", "r_hip", "r_knee")
    nominal = {"l_hip": p.stance_hip, "l_knee": p.stance_knee, "r_hip": p.stance_hip,
               "r_knee": p.stance_knee, "l_wheel": 0.0, "r_wheel": 0.0,
               **{f"arm_j{k + 1}": p.arm_ready[k] for k in range(6)},
               "finger_l": 0.0, "finger_r": 0.0}
    spec = RobotSpec(
        params=p,
        links=tuple(links),
        leg_joints=leg,
        wheel_joints=("l_wheel", "r_wheel"),
        arm_joints=tuple(f"arm_j{k + 1}" for k in range(6)),
        gripper_joints=("finger_l", "finger_r"),
        contact_frames=("l_contact", "r_contact"),
        wheel_links=("l_tire", "r_tire"),
        arm_links=("arm_base", *(f"arm_link{k + 1}" for k in range(6))),
        gripper_frame="grasp_site",
        imu_frame="imu",
        nominal=nominal,
    )
    _validate(spec)
    return spec


def _validate(spec: RobotSpec) -> None:
    names = [l.name for l in spec.links]
    joints = list(spec.joint_names)
    clash = set(names) & set(joints)
    if clash:  # docs/design.md: same-named link and joint break frame lookup
        raise ValueError(f"link and joint names must differ; both use {sorted(clash)}")
    if len(set(names)) != len(names) or len(set(joints)) != len(joints):
        raise ValueError("link and joint names must be unique")
    for link in spec.links:
        if link.parent is not None and link.parent not in names:
            raise ValueError(f"link {link.name!r} has unknown parent {link.parent!r}")


DEFAULT_SPEC = build_spec()
