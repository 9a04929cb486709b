"""A relay baton carried along a randomised path, and the robot with a camera on its gripper.

The baton (a red capsule, upright) is held out by a runner that walks away from the robot along
a straight track at a set pace and sways it from side to side. The runner is physics, not a
script: the world steps its physics inside `mujoco.rollout` with no per-step hook and resets
objects to the model's qpos0 at rest, so neither mocap nor commanded joints can move it. Instead:
- `baton_track`: a slide along the track; a constant-force motor (an affine-bias actuator, its
  control unused) against the slide's damping walks it at `speed` once up to pace;
- `baton_sway`: a slide across the track with a spring, started off its rest by `sway`, so the
  baton swings from side to side with `sway_period`.
The baton hangs off the sway slide's body; nothing holds it to the hand. Its height is fixed:
the runner holds it at `height`. The track starts `distance` ahead of the robot at `lateral`,
turned by `heading`.

The scene also carries the gripper camera (sim.camera) and a touch sensor on each finger.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
from typing import ClassVar

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.mjcf import MjcfOptions

from ..camera import CameraConfig, add_gripper_camera
from .compose import (add_geom, add_site_sensors, check_finite, check_positive, UniformDraws,
                      robot_spec, set_inertial, yaw_quat)

TRACK_JOINT = "baton_track"
SWAY_JOINT = "baton_sway"
BATON_GEOM = "baton"
BATON_SITE = "baton_centre"
BATON_POS_SENSOR = "baton_pos"  # framepos of the baton's centre (world) [m]
BATON_QUAT_SENSOR = "baton_quat"  # framequat (world, w x y z); its axis is the frame's z
TOUCH_SENSORS = ("finger_l_touch", "finger_r_touch")  # [N] normal force on each finger
BATON_RGBA = (0.9, 0.12, 0.08, 1.0)  # the detector's colour
_HIDDEN_GROUP = 5  # sites the camera must not see


@dataclass(frozen=True)
class BatonConfig:
    """One baton run. Lengths [m], angles [rad], speeds [m/s], times [s], masses [kg]."""

    distance: float = 1.2  # x of the track's start (the robot starts at the origin facing +x)
    lateral: float = 0.0  # y of the track's start
    heading: float = 0.0  # the track's direction from +x
    height: float = 0.5  # the baton's centre above the floor
    speed: float = 0.15  # the runner's pace along the track
    sway: float = 0.04  # half the side-to-side swing (signed: its first swing's side)
    sway_period: float = 4.0
    radius: float = 0.018  # a relay baton is about 38 mm across
    half_length: float = 0.13  # of the capsule's cylinder (0.3 m long with its caps)
    runner_mass: float = 3.0
    hand_mass: float = 3.0  # the runner's hand with the baton on the sway slide
    track_damping: float = 200.0  # [N s/m] the runner's pace holds against pulls
    friction: float = 1.2

    def __post_init__(self):
        check_finite(self)
        check_positive(self, ("distance", "height", "sway_period", "radius", "half_length",
                              "runner_mass", "hand_mass", "track_damping", "friction"))
        if self.speed < 0:
            raise ValueError(f"BatonConfig.speed must be >= 0, got {self.speed}")
        if self.height <= self.half_length + self.radius:
            raise ValueError("BatonConfig.height: the baton would reach into the floor")

    @property
    def length(self) -> float:
        """[m] end to end, caps included."""
        return 2 * (self.half_length + self.radius)

    @property
    def sway_stiffness(self) -> float:
        """[N/m] of the sway slide's spring for `sway_period` with the hand's mass."""
        return self.hand_mass * (2 * math.pi / self.sway_period) ** 2

    def track_start(self) -> np.ndarray:
        return np.array([self.distance, self.lateral, self.height])


@dataclass(frozen=True)
class BatonRandomization(UniformDraws):
    """Per-seed draws of the run around a base config: uniform in [lo, hi] per field."""

    config_type: ClassVar[type] = BatonConfig

    distance: tuple[float, float] = (1.0, 1.4)  # [m]
    lateral: tuple[float, float] = (-0.15, 0.15)  # [m]
    heading: tuple[float, float] = (-0.3, 0.3)  # [rad]
    height: tuple[float, float] = (0.45, 0.6)  # [m]
    speed: tuple[float, float] = (0.08, 0.2)  # [m/s]
    sway: tuple[float, float] = (-0.05, 0.05)  # [m]
    sway_period: tuple[float, float] = (3.0, 6.0)  # [s]


def baton_spec(cfg: BatonConfig | None = None, camera: CameraConfig | None = None,
               spec: RobotSpec = DEFAULT_SPEC, opts: MjcfOptions | None = None) -> mujoco.MjSpec:
    """The robot (from its spec, first in qpos) with its gripper camera and finger touch
    sensors, and the runner with the baton, as an editable MjSpec."""
    cfg = cfg or BatonConfig()
    s = robot_spec("baton_scene", spec, opts)
    add_gripper_camera(s, camera or CameraConfig(), spec)
    for finger, sensor in zip(spec.gripper_joints, TOUCH_SENSORS):
        body = s.body(f"{finger}_link")
        site = body.add_site(name=f"{sensor}_site", type=mujoco.mjtGeom.mjGEOM_BOX,
                             size=[0.014, 0.01, 0.045], pos=[0.0, 0.0, 0.038],
                             group=_HIDDEN_GROUP)
        s.add_sensor(name=sensor, type=mujoco.mjtSensor.mjSENS_TOUCH,
                     objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site.name)

    track = s.worldbody.add_body(name="baton_runner", pos=list(cfg.track_start()),
                                 quat=yaw_quat(cfg.heading))
    set_inertial(track, cfg.runner_mass, (0.1, 0.1, 0.1))
    track.add_joint(name=TRACK_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0],
                    damping=cfg.track_damping)
    # the hand's defined place is `sway` aside and its slide starts there (qpos0 = ref), the
    # spring's rest `sway` back on the track line: it swings between +sway and -sway
    hand = track.add_body(name="baton_hand", pos=[0.0, cfg.sway, 0.0])
    set_inertial(hand, cfg.hand_mass, (0.05, 0.05, 0.05))
    hand.add_joint(name=SWAY_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 1.0, 0.0],
                   ref=cfg.sway, springref=0.0, stiffness=cfg.sway_stiffness)
    add_geom(hand, BATON_GEOM, mujoco.mjtGeom.mjGEOM_CAPSULE, (cfg.radius, cfg.half_length),
             (0.0, 0.0, 0.0), BATON_RGBA, friction=cfg.friction, condim=4)
    hand.add_site(name=BATON_SITE, pos=[0.0, 0.0, 0.0], size=[0.005, 0, 0], group=_HIDDEN_GROUP)
    add_site_sensors(s, BATON_SITE, BATON_POS_SENSOR, BATON_QUAT_SENSOR)
    motor = s.add_actuator(name="baton_runner_pace", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                           target=TRACK_JOINT)
    motor.gainprm = [0.0] * 10  # the control is never set: the bias alone walks it
    motor.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    motor.biasprm = [cfg.track_damping * cfg.speed] + [0.0] * 9
    return s


def baton_model(cfg: BatonConfig | None = None, camera: CameraConfig | None = None,
                spec: RobotSpec = DEFAULT_SPEC,
                opts: MjcfOptions | None = None) -> mujoco.MjModel:
    """The compiled baton scene (robot first: its coordinates are the prefix of qpos/qvel)."""
    return baton_spec(cfg, camera, spec, opts).compile()


def baton_axis(quat_wxyz: np.ndarray) -> np.ndarray:
    """[3] the baton's axis (world) from its framequat."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat_wxyz, float))
    return R.reshape(3, 3)[:, 2]


def off_axis(point: np.ndarray, centre: np.ndarray, axis: np.ndarray, half: float) -> float:
    """[m] distance of world `point` from the baton's axis segment (centre +- half along axis)."""
    d = np.asarray(point) - centre
    along = float(np.clip(d @ axis, -half, half))
    return float(np.linalg.norm(d - along * axis))
