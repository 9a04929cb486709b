"""A standing fan with a rotary speed knob that clicks through detents, composed with the robot.

World frame: the robot starts at the origin facing +x; the fan stands in front of it. The fan's
control console slopes up towards the robot by `FanConfig.tilt`, and the knob stands out of it.
The knob frame (`fan_console` body) has its origin on the knob's axis at the console face, z
into the console along the axis, y to the robot's left along the face, x down the slope. At
yaw 0 and tilt t: z = (cos t, 0, -sin t), x = (-sin t, 0, -cos t).

Joints (object joints of the scene, `sim.world.BatchedWorld.object_qpos`):
- `fan_knob`: the knob's hinge about the knob frame's z; positive turns it clockwise as seen by
  the robot. Detent k (0: off) sits at k * `detent_pitch`; the knob stops a little beyond the
  first and the last.
- `fan_plunger`: the detent's spring-loaded ball on a slide, radial to the knob's axis.

The detent is contact physics: behind the face the knob carries a ring of teeth (capsules
parallel to its axis); the ball, pressed inwards by its spring, sits in the gap between two
teeth. Turning the knob makes a tooth push the ball out against the spring, which resists up to
a torque threshold; past the tooth's crest the spring pushes the knob on into the next gap. A
torque computed from the knob angle (`qfrc_applied`) would be simpler, but the world steps its
physics inside `mujoco.rollout`, where no per-step callback runs: held over a 20 ms control step
it would lag the knob, and a person at teleop could not feel it at all. The teeth and the ball
collide only with each other (their own contact bit), not with the robot or the housing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
from typing import ClassVar

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.mjcf import MjcfOptions

from .compose import (add_geom, add_site_sensors, check_finite, check_positive, UniformDraws,
                      mat_quat, robot_spec, rot_z, set_inertial, yaw_quat)

KNOB_JOINT = "fan_knob"
PLUNGER_JOINT = "fan_plunger"
KNOB_SITE = "fan_knob_grasp"  # between the fin's faces, where the fingers close
KNOB_POS_SENSOR = "fan_knob_pos"  # framepos of KNOB_SITE (world) [m]
KNOB_QUAT_SENSOR = "fan_knob_quat"  # framequat of KNOB_SITE (world, w x y z)
_DETENT_BITS = (32, 32)  # the teeth and the ball touch each other only (no robot or scene bit)
_CAM_DEPTH = 0.03  # [m] teeth and ball behind the console face, along the knob axis
_HOUSING = (0.26, 0.28)  # [m] depth, width of the fan's tower
_PLASTIC = (0.92, 0.92, 0.95, 1.0)
_KNOB_RGBA = (0.15, 0.35, 0.75, 1.0)


@dataclass(frozen=True)
class FanConfig:
    """One fan. Lengths [m], angles [rad], masses [kg], forces [N], torques [N m]."""

    distance: float = 0.95  # x of the knob's point on the console face (robot starts at x = 0)
    lateral: float = 0.0  # y of that point
    yaw: float = 0.0  # turn of the whole fan about the vertical
    knob_height: float = 0.6  # that point above the floor
    tilt: float = 0.5  # the console face's normal above the horizontal
    positions: int = 4  # detents: off, 1, 2, 3
    teeth: int = 8  # around the ring: detent_pitch = 2 pi / teeth
    hub_radius: float = 0.025
    hub_length: float = 0.015  # out of the face
    fin_length: float = 0.05  # the grip bar across the hub, along x at angle 0
    fin_thickness: float = 0.012  # between the fingers
    fin_depth: float = 0.04  # out of the hub's face
    grasp_inset: float = 0.014  # the grasp point behind the fin's front face
    knob_mass: float = 0.05
    knob_damping: float = 0.002  # [N m s/rad]
    knob_armature: float = 0.001  # [kg m^2] the knob's gear train, reflected
    ring_radius: float = 0.02  # teeth centres from the axis
    tooth_radius: float = 0.004
    ball_radius: float = 0.005
    detent_force: float = 5.0  # [N] the plunger's spring on the ball seated in a gap
    plunger_stiffness: float = 500.0  # [N/m]
    plunger_mass: float = 0.05
    plunger_armature: float = 0.2  # [kg] its spring's and slide's inertia, reflected
    friction: float = 1.2  # the fin's sliding friction
    cam_friction: float = 0.1  # greased teeth and ball

    def __post_init__(self):
        check_finite(self)
        check_positive(self, ("positions", "teeth", "hub_radius", "hub_length", "fin_length",
                              "fin_thickness", "fin_depth", "grasp_inset", "knob_mass",
                              "knob_armature", "ring_radius", "tooth_radius", "ball_radius",
                              "detent_force", "plunger_stiffness", "plunger_mass", "friction"))
        if self.positions < 2 or self.positions > self.teeth:
            raise ValueError(f"FanConfig.positions must lie in [2, teeth], got {self.positions}")
        if not 0.0 <= self.tilt < 1.2:
            raise ValueError(f"FanConfig.tilt must lie in [0, 1.2) rad, got {self.tilt}")
        if self.tooth_radius + self.ball_radius <= self.ring_radius * math.sin(
                0.5 * self.detent_pitch):
            raise ValueError("the ball would fall between two teeth: tooth_radius + ball_radius "
                             "must exceed the gap's half chord")
        if not 0 < self.grasp_inset < self.fin_depth:
            raise ValueError("grasp_inset must lie within the fin's depth")

    @property
    def detent_pitch(self) -> float:
        """[rad] from one detent to the next."""
        return 2 * math.pi / self.teeth

    @property
    def seat_radius(self) -> float:
        """[m] the ball's centre from the axis when seated in a gap between two teeth."""
        half = self.ring_radius * math.sin(0.5 * self.detent_pitch)
        return (self.ring_radius * math.cos(0.5 * self.detent_pitch)
                + math.sqrt((self.tooth_radius + self.ball_radius) ** 2 - half * half))

    @property
    def crest_radius(self) -> float:
        """[m] the ball's centre from the axis on a tooth's crest."""
        return self.ring_radius + self.tooth_radius + self.ball_radius

    def knob_rotation(self, angle: float = 0.0) -> np.ndarray:
        """[3, 3] the knob frame in the world at knob angle `angle` [rad]."""
        c, s = math.cos(self.tilt), math.sin(self.tilt)
        R_tilt = np.array([[-s, 0.0, c], [0.0, 1.0, 0.0], [-c, 0.0, -s]])
        return rot_z(self.yaw) @ R_tilt @ rot_z(angle)

    def knob_origin(self) -> np.ndarray:
        """[3] world position of the knob's axis point on the console face [m]."""
        return np.array([self.distance, self.lateral, self.knob_height])

    def grasp_local(self) -> np.ndarray:
        """[3] the grasp point in the knob frame [m]."""
        return np.array([0.0, 0.0, -(self.hub_length + self.fin_depth - self.grasp_inset)])


@dataclass(frozen=True)
class FanRandomization(UniformDraws):
    """Per-seed draws of the fan around a base config: uniform in [lo, hi] per field."""

    config_type: ClassVar[type] = FanConfig

    distance: tuple[float, float] = (0.85, 1.1)  # [m]
    lateral: tuple[float, float] = (-0.08, 0.08)  # [m]
    yaw: tuple[float, float] = (-0.1, 0.1)  # [rad]
    knob_height: tuple[float, float] = (0.5, 0.65)  # [m]
    detent_force: tuple[float, float] = (3.5, 6.5)  # [N]


def fan_spec(cfg: FanConfig | None = None, spec: RobotSpec = DEFAULT_SPEC,
             opts: MjcfOptions | None = None) -> mujoco.MjSpec:
    """The robot (from its spec, first in qpos) and the fan, as an editable MjSpec."""
    cfg = cfg or FanConfig()
    s = robot_spec("fan_scene", spec, opts)
    origin = cfg.knob_origin()
    box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER

    # the tower, in a yaw-only frame on the floor under the knob: x away from the robot
    depth, width = _HOUSING
    tower = s.worldbody.add_body(name="fan", pos=[origin[0], origin[1], 0.0],
                                 quat=yaw_quat(cfg.yaw))
    top = cfg.knob_height - 0.08
    add_geom(tower, "fan_tower", box, (0.5 * depth, 0.5 * width, 0.5 * top),
             (0.5 * depth - 0.02, 0.0, 0.5 * top), _PLASTIC)
    head_z = cfg.knob_height + 0.3
    add_geom(tower, "fan_neck", cyl, (0.02, 0.5 * (head_z - top)),
             (depth - 0.05, 0.0, 0.5 * (head_z + top)), _PLASTIC)
    add_geom(tower, "fan_head", cyl, (0.2, 0.05), (depth - 0.05, 0.0, head_z), _PLASTIC,
             quat=[math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])  # faces -x

    # the sloped console in the knob frame, its face the plane z = 0
    console = s.worldbody.add_body(name="fan_console", pos=list(origin),
                                   quat=mat_quat(cfg.knob_rotation()))
    add_geom(console, "fan_console_box", box, (0.07, 0.12, 0.035), (0.0, 0.0, 0.035), _PLASTIC)

    knob = console.add_body(name="fan_knob_body", pos=[0.0, 0.0, 0.0])
    set_inertial(knob, cfg.knob_mass, (cfg.hub_radius, cfg.hub_radius, 0.5 * cfg.hub_length),
                 (0.0, 0.0, -0.5 * cfg.hub_length))
    top_angle = (cfg.positions - 1) * cfg.detent_pitch
    knob.add_joint(name=KNOB_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0],
                   range=[-0.15, top_angle + 0.15], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                   damping=cfg.knob_damping, armature=cfg.knob_armature)
    add_geom(knob, "fan_knob_hub", cyl, (cfg.hub_radius, 0.5 * cfg.hub_length),
             (0.0, 0.0, -0.5 * cfg.hub_length), _KNOB_RGBA)
    add_geom(knob, "fan_knob_fin", box,
             (0.5 * cfg.fin_length, 0.5 * cfg.fin_thickness, 0.5 * cfg.fin_depth),
             (0.0, 0.0, -cfg.hub_length - 0.5 * cfg.fin_depth), _KNOB_RGBA,
             friction=cfg.friction, condim=4)  # torsional friction: the fin twists between
    knob.add_site(name=KNOB_SITE, pos=list(cfg.grasp_local()), size=[0.006, 0, 0])
    # the ring of teeth behind the face; gap k lies on the plunger's line (knob x) at angle
    # k * pitch, so the ball seats in a gap at every detent
    for i in range(cfg.teeth):
        a = (i + 0.5) * cfg.detent_pitch
        add_geom(knob, f"fan_knob_tooth{i}", mujoco.mjtGeom.mjGEOM_CAPSULE,
                 (cfg.tooth_radius, 0.004),
                 (cfg.ring_radius * math.cos(a), -cfg.ring_radius * math.sin(a), _CAM_DEPTH),
                 (0.6, 0.6, 0.6, 1.0), friction=cfg.cam_friction, contact_bits=_DETENT_BITS)

    # the plunger: its ball on a slide along the knob frame's x, seated at slide position 0
    plunger = console.add_body(name="fan_plunger_body", pos=[cfg.seat_radius, 0.0, _CAM_DEPTH])
    set_inertial(plunger, cfg.plunger_mass, (cfg.ball_radius,) * 3)
    lift = cfg.crest_radius - cfg.seat_radius
    plunger.add_joint(name=PLUNGER_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0],
                      range=[-0.002, lift + 0.003], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                      stiffness=cfg.plunger_stiffness,
                      springref=-cfg.detent_force / cfg.plunger_stiffness,
                      damping=2.0, armature=cfg.plunger_armature)
    add_geom(plunger, "fan_plunger_ball", mujoco.mjtGeom.mjGEOM_SPHERE, (cfg.ball_radius,),
             (0.0, 0.0, 0.0), (0.6, 0.6, 0.6, 1.0), friction=cfg.cam_friction,
             contact_bits=_DETENT_BITS)
    add_site_sensors(s, KNOB_SITE, KNOB_POS_SENSOR, KNOB_QUAT_SENSOR)
    return s


def fan_model(cfg: FanConfig | None = None, spec: RobotSpec = DEFAULT_SPEC,
              opts: MjcfOptions | None = None) -> mujoco.MjModel:
    """The compiled fan scene (robot first: its coordinates are the prefix of qpos/qvel)."""
    return fan_spec(cfg, spec, opts).compile()


def knob_pose(cfg: FanConfig, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """World position [3] [m] of the grasp point and the knob frame's rotation [3, 3] at knob
    angle `angle` [rad]: the fan's kinematics, as an operator who knows the fan computes it."""
    R = cfg.knob_rotation(angle)
    return cfg.knob_origin() + R @ cfg.grasp_local(), R
