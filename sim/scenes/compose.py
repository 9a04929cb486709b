"""Composing a task scene: the robot's MJCF from its spec as an MjSpec, then object bodies added
after it (so that the robot's joints stay the prefix of qpos/qvel), with the geoms, inertias and
rotations every scene builds them from."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import ClassVar

import mujoco
import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.mjcf import MjcfOptions, to_mjcf

SCENE_CONTACT_BITS = (1, 1)  # contype, conaffinity: every robot geom and the floor touch it


def robot_spec(name: str, spec: RobotSpec = DEFAULT_SPEC,
               opts: MjcfOptions | None = None) -> mujoco.MjSpec:
    """The robot alone (from its spec, first in qpos) as an editable MjSpec named `name`."""
    return mujoco.MjSpec.from_string(to_mjcf(spec, opts, name=name))


def check_finite(cfg) -> None:
    """ValueError naming the first float field of dataclass `cfg` that is not finite."""
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{type(cfg).__name__}.{f.name} must be finite, got {v}")


def check_positive(cfg, names: tuple[str, ...]) -> None:
    bad = [n for n in names if getattr(cfg, n) <= 0]
    if bad:
        raise ValueError(f"{type(cfg).__name__} fields must be positive: {bad}")


class UniformDraws:
    """Base of a scene's per-seed randomisation (a frozen dataclass): each field is a (lo, hi)
    range of the `config_type` field of that name; `sample` draws them uniformly, in field
    order, over `base` (default: the config's defaults)."""

    config_type: ClassVar[type]

    def sample(self, rng: np.random.Generator, base=None):
        draws = {}
        for f in fields(self):
            lo, hi = getattr(self, f.name)
            if lo > hi:
                raise ValueError(f"{type(self).__name__}.{f.name}: lower bound {lo} > upper {hi}")
            draws[f.name] = float(rng.uniform(lo, hi))
        return replace(base if base is not None else self.config_type(), **draws)


def box_inertia(mass: float, half) -> list[float]:
    """Diagonal inertia [kg m^2] of a solid box of half sizes `half` [m]."""
    a, b, c = (2 * h for h in half)
    return [mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12, mass * (a * a + b * b) / 12]


def set_inertial(body, mass: float, half, ipos=(0.0, 0.0, 0.0)) -> None:
    """Give `body` the explicit inertia of a box of half sizes `half` [m] centred at `ipos`."""
    body.mass, body.ipos = mass, list(ipos)
    body.inertia = box_inertia(mass, half)
    body.explicitinertial = True


def add_geom(body, name: str, kind, size, pos, rgba, friction: float | None = None, quat=None,
             condim: int = 3, contact_bits: tuple[int, int] = SCENE_CONTACT_BITS):
    g = body.add_geom(name=name, type=kind, size=list(size) + [0.0] * (3 - len(size)),
                      pos=list(pos), rgba=list(rgba))
    g.contype, g.conaffinity = contact_bits
    if friction is not None:
        g.friction = [friction, 0.01, 0.001]
    g.condim = condim
    if quat is not None:
        g.quat = list(quat)
    return g


def yaw_quat(angle: float) -> list[float]:
    """w x y z of a turn by `angle` [rad] about the vertical."""
    return [math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle)]


def mat_quat(R: np.ndarray) -> list[float]:
    """w x y z of the rotation matrix R [3, 3]."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(9))
    return list(q)


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def add_site_sensors(s: mujoco.MjSpec, site: str, pos_sensor: str,
                     quat_sensor: str | None = None) -> None:
    """framepos (world [m]) and optionally framequat (world, w x y z) sensors of `site`."""
    pairs = [(pos_sensor, mujoco.mjtSensor.mjSENS_FRAMEPOS)]
    if quat_sensor is not None:
        pairs.append((quat_sensor, mujoco.mjtSensor.mjSENS_FRAMEQUAT))
    for name, kind in pairs:
        s.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)
