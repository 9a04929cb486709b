"""A hinged door with a sprung lever handle and a contact latch, composed with the robot.

World frame: the robot starts at the origin facing +x; the door stands across its path. The door
frame (`door` body) sits on the hinge line at the door's robot-side face, x into the door, z up;
the panel spans y in [-width, 0] (the free edge at -width). At yaw 0 the face is the plane
x = distance and the handle's spindle meets it at (distance, lateral).

Joints (object joints of the scene, `sim.world.BatchedWorld.object_qpos`):
- `door_hinge`: vertical hinge with damping; 0 is closed against its stop, positive opens the
  door towards the robot (pull) or away from it (push).
- `door_handle`: the lever on a spindle along the door's normal; positive turns the lever's free
  end down; a return spring holds it against its rest stop at 0.

The latch is contact physics: a tongue on the handle reaches past the free edge behind a strike
fixed to the frame, so the closed door cannot swing open. Turning the lever lifts the tongue;
beyond `DoorConfig.latch_clear_angle` it passes over the strike. Nothing is welded and nothing is
switched: the fingers must grasp the lever (contact and friction) to turn it and pull the door.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
from typing import ClassVar

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.mjcf import MjcfOptions

from .compose import (add_geom, add_site_sensors, box_inertia, check_finite, check_positive,
                      UniformDraws, robot_spec, rot_x, rot_z)

HINGE_JOINT = "door_hinge"
HANDLE_JOINT = "door_handle"
HANDLE_SITE = "door_handle_grasp"  # on the lever where the fingers close
HANDLE_POS_SENSOR = "door_handle_pos"  # framepos of HANDLE_SITE (world) [m]
HANDLE_QUAT_SENSOR = "door_handle_quat"  # framequat of HANDLE_SITE (world, w x y z)

_TONGUE_HALF = (0.006, 0.005)  # [m] half thickness of the latch tongue: door normal, vertical
_TONGUE_REACH = 0.02  # [m] how far the tongue reaches past the free edge
_STRIKE_GAP = 0.003  # [m] strike to free edge
# tongue on strike: greased metal (with friction 1 a 20 N pull on the door pins the tongue, and
# the lever can no longer be turned by hand)
_LATCH_FRICTION = 0.1


@dataclass(frozen=True)
class DoorConfig:
    """One door. Lengths [m], angles [rad], masses [kg], damping [N m s/rad]."""

    push: bool = False  # False: the door opens towards the robot (pull)
    distance: float = 1.05  # x of the door face at the spindle (robot base starts at x = 0)
    lateral: float = 0.0  # y of the spindle
    yaw: float = 0.0  # turn of the whole door about the vertical
    width: float = 0.6
    height: float = 1.0
    thickness: float = 0.03
    mass: float = 3.0  # panel
    hinge_damping: float = 1.0
    open_range: float = 1.6  # the hinge's travel from closed
    handle_height: float = 0.6  # spindle above the floor
    handle_standoff: float = 0.06  # lever axis in front of the door face
    handle_edge_offset: float = 0.07  # spindle from the free edge
    lever_length: float = 0.12  # towards the hinge side
    lever_radius: float = 0.015
    grasp_offset: float = 0.085  # grasp point along the lever from the spindle
    handle_mass: float = 0.2
    handle_stiffness: float = 0.8  # [N m/rad] return spring
    # [rad] the spring's rest lies this far beyond the rest stop: 0.2 N m hold the lever against
    # its own weight (0.12 N m)
    handle_preload: float = 0.25
    handle_damping: float = 0.03
    handle_range: float = 1.0  # the lever's travel from rest
    latch_clearance: float = 0.01  # strike top above the tongue's top at rest
    wall_length: float = 0.6  # of the wall on either side of the doorway (0: no wall)
    friction: float = 1.2  # sliding friction of the lever (MuJoCo takes the larger of a pair)

    def __post_init__(self):
        check_finite(self)
        check_positive(self, ("width", "height", "thickness", "mass", "handle_mass",
                              "handle_stiffness", "lever_length", "lever_radius",
                              "handle_standoff", "handle_edge_offset", "open_range",
                              "handle_range", "friction"))
        if self.hinge_damping < 0 or self.handle_damping < 0 or self.wall_length < 0:
            raise ValueError("damping and wall_length must be >= 0")
        if not 0 < self.grasp_offset < self.lever_length:
            raise ValueError("grasp_offset must lie on the lever (0, lever_length)")
        if self.handle_edge_offset >= self.width - self.lever_length:
            raise ValueError("the lever must fit on the door: handle_edge_offset + lever_length "
                             "< width")
        if self.latch_clear_angle >= self.handle_range:
            raise ValueError(f"the lever cannot turn far enough to free the latch: clear angle "
                             f"{self.latch_clear_angle:.3f} rad >= handle_range")

    @property
    def latch_clear_angle(self) -> float:
        """[rad] handle angle beyond which the tongue's underside at the free edge clears the
        strike (conservative: the tongue's own tilt only helps)."""
        lift = self.latch_clearance + 2 * _TONGUE_HALF[1]
        return math.asin(min(1.0, lift / self.handle_edge_offset))

    @property
    def doorway(self) -> tuple[float, float]:
        """(lowest, highest) door-frame y [m] of the gap in the wall: from the wall past the
        strike to the wall clear of the panel's swing at the hinge."""
        return (-(self.width + _STRIKE_GAP + _TONGUE_REACH + 0.005), self.thickness + 0.005)

    @property
    def opening_sign(self) -> float:
        """+1 (pull): opening moves the free edge towards -x of the door frame (the robot)."""
        return -1.0 if self.push else 1.0

    def door_origin(self) -> np.ndarray:
        """[3] world position of the door frame (hinge line at the face, floor level) [m]."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([0.0, -self.width + self.handle_edge_offset])  # spindle foot in door xy
        return np.array([self.distance - (c * local[0] - s * local[1]),
                         self.lateral - (s * local[0] + c * local[1]), 0.0])

    def spindle_local(self) -> np.ndarray:
        """[3] the lever's axis point in the door frame (on the robot side of the face) [m]."""
        return np.array([-self.handle_standoff, -self.width + self.handle_edge_offset,
                         self.handle_height])


@dataclass(frozen=True)
class DoorRandomization(UniformDraws):
    """Per-seed draws of the door around a base config: uniform in [lo, hi] per field."""

    config_type: ClassVar[type] = DoorConfig

    distance: tuple[float, float] = (0.95, 1.2)  # [m]
    lateral: tuple[float, float] = (-0.08, 0.08)  # [m]
    yaw: tuple[float, float] = (-0.1, 0.1)  # [rad]
    mass: tuple[float, float] = (2.0, 5.0)  # [kg]
    hinge_damping: tuple[float, float] = (0.5, 2.0)  # [N m s/rad]
    handle_height: tuple[float, float] = (0.55, 0.65)  # [m]


def door_spec(cfg: DoorConfig | None = None, spec: RobotSpec = DEFAULT_SPEC,
              opts: MjcfOptions | None = None) -> mujoco.MjSpec:
    """The robot (from its spec, first in qpos) and the door, as an editable MjSpec."""
    cfg = cfg or DoorConfig()
    s = robot_spec("door_scene", spec, opts)
    W, T, H = cfg.width, cfg.thickness, cfg.height
    half_yaw = 0.5 * cfg.yaw
    door = s.worldbody.add_body(name="door", pos=list(cfg.door_origin()),
                                quat=[math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)])
    panel_half = (0.5 * T, 0.5 * W, 0.5 * H)
    panel_pos = (0.5 * T, -0.5 * W, 0.01 + 0.5 * H)  # 1 cm above the floor
    door.mass, door.ipos = cfg.mass, list(panel_pos)
    door.inertia = box_inertia(cfg.mass, panel_half)
    door.explicitinertial = True
    door.add_joint(name=HINGE_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE,
                   axis=[0.0, 0.0, -cfg.opening_sign], range=[0.0, cfg.open_range],
                   limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=cfg.hinge_damping,
                   armature=0.01)
    add_geom(door, "door_panel", mujoco.mjtGeom.mjGEOM_BOX, panel_half, panel_pos,
          (0.70, 0.55, 0.35, 1.0))

    # the lever, on the robot's side of the door in both variants
    spindle = cfg.spindle_local()
    handle = door.add_body(name="door_lever", pos=list(spindle))
    handle.mass = cfg.handle_mass
    handle.ipos = [0.0, 0.5 * cfg.lever_length, 0.0]
    handle.inertia = box_inertia(cfg.handle_mass, (cfg.lever_radius, 0.5 * cfg.lever_length,
                                                    cfg.lever_radius))
    handle.explicitinertial = True
    handle.add_joint(name=HANDLE_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[-1.0, 0.0, 0.0],
                     range=[0.0, cfg.handle_range], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                     stiffness=cfg.handle_stiffness, springref=-cfg.handle_preload,
                     damping=cfg.handle_damping, armature=0.001)
    metal = (0.75, 0.75, 0.78, 1.0)
    add_geom(handle, "door_spindle", mujoco.mjtGeom.mjGEOM_CYLINDER,
          (0.01, 0.5 * cfg.handle_standoff), (0.5 * cfg.handle_standoff, 0.0, 0.0), metal,
          quat=[math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])  # axis along x
    add_geom(handle, "door_lever_bar", mujoco.mjtGeom.mjGEOM_CAPSULE,
          (cfg.lever_radius, 0.5 * cfg.lever_length), (0.0, 0.5 * cfg.lever_length, 0.0), metal,
          friction=cfg.friction, condim=4,  # torsional friction too: the bar twists between
          quat=[math.cos(math.pi / 4), -math.sin(math.pi / 4), 0.0, 0.0])  # axis along y
    handle.add_site(name=HANDLE_SITE, pos=[0.0, cfg.grasp_offset, 0.0], size=[0.008, 0, 0])
    # the tongue: inside the door's thickness, from the spindle past the free edge
    reach = cfg.handle_edge_offset + _TONGUE_REACH
    tongue_x = cfg.handle_standoff + 0.5 * T
    add_geom(handle, "door_latch_tongue", mujoco.mjtGeom.mjGEOM_BOX,
          (_TONGUE_HALF[0], 0.5 * reach, _TONGUE_HALF[1]), (tongue_x, -0.5 * reach, 0.0), metal,
          friction=_LATCH_FRICTION)

    # the strike, fixed to the frame beyond the free edge, on the opening side of the tongue:
    # towards the robot (pull) or away from it (push)
    strike_depth = 0.016
    face = 0.5 * T - cfg.opening_sign * (_TONGUE_HALF[0] + 0.001)  # towards the tongue (door x)
    strike_x = face - cfg.opening_sign * 0.5 * strike_depth
    z_top = cfg.handle_height + _TONGUE_HALF[1] + cfg.latch_clearance
    z_bottom = cfg.handle_height - 0.04
    strike_local = np.array([strike_x, -W - _STRIKE_GAP - 0.5 * _TONGUE_REACH,
                             0.5 * (z_top + z_bottom)])
    c, sn = math.cos(cfg.yaw), math.sin(cfg.yaw)
    origin = cfg.door_origin()
    strike_world = origin + np.array([c * strike_local[0] - sn * strike_local[1],
                                      sn * strike_local[0] + c * strike_local[1], strike_local[2]])
    frame = s.worldbody.add_body(name="door_frame", pos=list(strike_world),
                                 quat=[math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)])
    add_geom(frame, "door_strike", mujoco.mjtGeom.mjGEOM_BOX,
          (0.5 * strike_depth, 0.5 * _TONGUE_REACH - 0.001, 0.5 * (z_top - z_bottom)),
          (0.0, 0.0, 0.0), (0.4, 0.4, 0.45, 1.0), friction=_LATCH_FRICTION)
    # the wall the door sits in, either side of the doorway (door frame, x in [0, thickness]):
    # past the strike on the free edge's side, clear of the panel's swing on the hinge side
    if cfg.wall_length > 0:
        wall = s.worldbody.add_body(name="door_wall", pos=list(origin),
                                    quat=[math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)])
        half = (0.5 * T, 0.5 * cfg.wall_length, 0.5 * (H + 0.1))
        low, high = cfg.doorway
        for name, y in (("door_wall_strike", low - half[1]), ("door_wall_hinge", high + half[1])):
            add_geom(wall, name, mujoco.mjtGeom.mjGEOM_BOX, half, (0.5 * T, y, half[2]),
                  (0.85, 0.85, 0.8, 0.5))

    add_site_sensors(s, HANDLE_SITE, HANDLE_POS_SENSOR, HANDLE_QUAT_SENSOR)
    return s


def door_model(cfg: DoorConfig | None = None, spec: RobotSpec = DEFAULT_SPEC,
               opts: MjcfOptions | None = None) -> mujoco.MjModel:
    """The compiled door scene (robot first: its coordinates are the prefix of qpos/qvel)."""
    return door_spec(cfg, spec, opts).compile()


def lever_pose(cfg: DoorConfig, hinge: float, handle: float,
               along: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World position [3] [m] of the point `along` [m] (default: the grasp point) on the lever,
    and the lever frame's rotation [3, 3] (x into the door, y along the lever, z up at rest), at
    hinge angle `hinge` and handle angle `handle` [rad]: the door's kinematics, as an operator who
    knows the door computes it."""
    R_door = rot_z(cfg.yaw) @ rot_z(-cfg.opening_sign * hinge)
    R_lever = R_door @ rot_x(-handle)
    along = cfg.grasp_offset if along is None else along
    p = cfg.door_origin() + R_door @ cfg.spindle_local() + R_lever @ np.array([0.0, along, 0.0])
    return p, R_lever
