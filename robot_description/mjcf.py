"""Write the MJCF (free joint, actuators, contacts, sensors, for MuJoCo) from a `RobotSpec`.

MuJoCo's URDF import welds the root and drops the base mass (docs/design.md), so the MJCF
is generated from the same spec as the URDF instead, body for body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .collision_spheres import sphere_links
from .spec import GROUP_ARM, GROUP_CHASSIS, GROUP_FINGER, GROUP_WHEEL, Geom, Link, RobotSpec

# Contact bit masks. MuJoCo lets two geoms collide when (contype1 & conaffinity2) or
# (contype2 & conaffinity1). The floor (and any scene object) is contype 1.
_WORLD_BIT = 1
_CONTACT_BITS = {
    GROUP_CHASSIS: (2, _WORLD_BIT),
    GROUP_WHEEL: (4, _WORLD_BIT),
    GROUP_ARM: (8, _WORLD_BIT | 2),  # the arm also hits the chassis: C_force sees self-collision
    GROUP_FINGER: (16, _WORLD_BIT),
}


@dataclass(frozen=True)
class MjcfOptions:
    """Simulation-side figures that live in the MJCF rather than in the robot's physics."""

    timestep: float = 0.005  # [s]; docs/design.md: 5 ms was more forgiving than 2 ms
    solver_iterations: int = 20
    ls_iterations: int = 10
    ground_friction: float = 1.0  # sliding friction coefficient of the floor
    arm_kp: tuple[float, ...] = (80.0, 80.0, 80.0, 20.0, 20.0, 20.0)  # [Nm/rad] low-level PD
    arm_kd: tuple[float, ...] = (3.0, 3.0, 3.0, 0.6, 0.6, 0.6)  # [Nm s/rad]
    gripper_kp: float = 300.0  # [N/m]
    gripper_kd: float = 10.0  # [N s/m]


def _f(v: float) -> str:
    return repr(float(v))


def _vec(v) -> str:
    return " ".join(_f(x) for x in v)


def rpy_to_quat_wxyz(rpy) -> tuple[float, float, float, float]:
    """URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll)) as a MuJoCo quaternion (w, x, y, z)."""
    r, p, y = (0.5 * a for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _geom(g: Geom, opts: MjcfOptions) -> str:
    contype, conaffinity = _CONTACT_BITS[g.group]
    extra = ' condim="3"' if g.group == GROUP_WHEEL else ""
    quat = "" if g.rpy == (0.0, 0.0, 0.0) else f' quat="{_vec(rpy_to_quat_wxyz(g.rpy))}"'
    return (f'<geom name="{g.name}" type="{g.kind}" size="{_vec(g.size)}" pos="{_vec(g.pos)}"{quat} '
            f'contype="{contype}" conaffinity="{conaffinity}" rgba="{_vec(g.rgba)}"{extra}/>')


def _body(spec: RobotSpec, link: Link, opts: MjcfOptions, depth: int) -> list[str]:
    pad = "  " * depth
    quat = "" if link.origin_rpy == (0.0, 0.0, 0.0) else (
        f' quat="{_vec(rpy_to_quat_wxyz(link.origin_rpy))}"')
    if link.inertial is None:  # massless marker frame
        return [f'{pad}<site name="{link.name}" pos="{_vec(link.origin_xyz)}"{quat} size="0.01"/>']
    out = [f'{pad}<body name="{link.name}" pos="{_vec(link.origin_xyz)}"{quat}>']
    i = link.inertial
    out.append(f'{pad}  <inertial pos="{_vec(i.com)}" mass="{_f(i.mass)}" '
               f'diaginertia="{_vec(i.inertia_diag)}"/>')
    if link.parent is None:
        out.append(f'{pad}  <freejoint name="root"/>')
    elif link.joint is not None:
        j = link.joint
        kind = {"revolute": "hinge", "continuous": "hinge", "prismatic": "slide"}[j.kind]
        rng = "" if j.kind == "continuous" else f' range="{_f(j.lower)} {_f(j.upper)}"'
        out.append(f'{pad}  <joint name="{j.name}" type="{kind}" axis="{_vec(j.axis)}"{rng} '
                   f'damping="{_f(j.damping)}" armature="{_f(j.armature)}"/>')
    out += [f"{pad}  {_geom(g, opts)}" for g in link.geoms]
    for child in spec.links:
        if child.parent == link.name:
            out += _body(spec, child, opts, depth + 1)
    out.append(f"{pad}</body>")
    return out


def _actuators(spec: RobotSpec, opts: MjcfOptions) -> list[str]:
    out = ["  <actuator>"]
    for name in (*spec.leg_joints, *spec.wheel_joints):
        e = spec.joint(name).effort
        out.append(f'    <motor name="{name}_motor" joint="{name}" ctrlrange="{_f(-e)} {_f(e)}"/>')
    for k, name in enumerate(spec.arm_joints):
        j = spec.joint(name)
        out.append(f'    <position name="{name}_pd" joint="{name}" kp="{_f(opts.arm_kp[k])}" '
                   f'kv="{_f(opts.arm_kd[k])}" ctrlrange="{_f(j.lower)} {_f(j.upper)}" '
                   f'forcerange="{_f(-j.effort)} {_f(j.effort)}"/>')
    for name in spec.gripper_joints:
        j = spec.joint(name)
        out.append(f'    <position name="{name}_pd" joint="{name}" kp="{_f(opts.gripper_kp)}" '
                   f'kv="{_f(opts.gripper_kd)}" ctrlrange="{_f(j.lower)} {_f(j.upper)}" '
                   f'forcerange="{_f(-j.effort)} {_f(j.effort)}"/>')
    out.append("  </actuator>")
    return out


def _sensors(spec: RobotSpec) -> list[str]:
    g = spec.gripper_frame
    out = ["  <sensor>",
           f'    <framepos name="gripper_pos" objtype="site" objname="{g}"/>',
           f'    <framequat name="gripper_quat" objtype="site" objname="{g}"/>',
           '    <framepos name="base_com" objtype="body" objname="base"/>',
           f'    <subtreecom name="arm_com" body="{spec.arm_links[0]}"/>']
    for name in spec.arm_joints:
        out.append(f'    <actuatorfrc name="{name}_torque" actuator="{name}_pd"/>')
    for name in spec.arm_links:
        out.append(f'    <contact name="{name}_contact" body1="{name}" data="force" '
                   'reduce="netforce"/>')
    # in the base frame: the arm's collision spheres against the chassis box (sim clearance)
    root = next(l for l in spec.links if l.parent is None).name
    for name in sphere_links(spec):
        for kind in ("pos", "quat"):
            out.append(f'    <frame{kind} name="{name}_{kind}_base" objtype="xbody" '
                       f'objname="{name}" reftype="xbody" refname="{root}"/>')
    for name in spec.wheel_links:  # world frame: wheel slip (sim.wheel_slip)
        out.append(f'    <framelinvel name="{name}_linvel" objtype="xbody" objname="{name}"/>')
        out.append(f'    <frameangvel name="{name}_angvel" objtype="xbody" objname="{name}"/>')
        out.append(f'    <framezaxis name="{name}_axis" objtype="xbody" objname="{name}"/>')
    out.append("  </sensor>")
    return out


def to_mjcf(spec: RobotSpec, opts: MjcfOptions | None = None,
            name: str = "wheel_legged_arm") -> str:
    opts = opts or MjcfOptions()
    root = next(l for l in spec.links if l.parent is None)
    lines = [f"<!-- Generated by robot_description.generate from spec {spec.hash()}; "
             "do not edit by hand. -->",
             f'<mujoco model="{name}">',
             '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
             f'  <option timestep="{_f(opts.timestep)}" integrator="implicitfast" '
             f'iterations="{opts.solver_iterations}" ls_iterations="{opts.ls_iterations}"/>',
             '  <visual><global offwidth="960" offheight="720"/></visual>',
             "  <worldbody>",
             '    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>',
             f'    <geom name="floor" type="plane" size="0 0 0.05" contype="{_WORLD_BIT}" '
             f'conaffinity="0" friction="{_f(opts.ground_friction)} 0.005 0.0001" '
             'rgba="0.8 0.8 0.8 1"/>']
    lines += _body(spec, root, opts, 2)
    lines.append("  </worldbody>")
    lines += _actuators(spec, opts)
    lines += _sensors(spec)
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"
