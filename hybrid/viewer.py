"""meshcat view of one world: robot, gripper target, command arrows, contact forces, who's in charge.

Geometry comes from the robot description (`RobotSpec` links and their box/capsule/cylinder
geoms) and, for a scene's objects, from the model; body poses from the simulator's kinematics of
the world's qpos (both through sim.scene_geometry), so the picture is exactly the simulated one. Scene tree (meshcat paths under /meshcat):

    (the root /meshcat and the /Grid are shifted by -base xy when `follow` is on)
    robot/<link>                  body pose (world frame), every frame
    robot/<link>/<geom>           the geom's fixed pose in the link frame
    robot/<link>/<geom>/shape     the meshcat object (cylinders turned from meshcat's y to z)
    robot/base/in_charge_<name>   the base box in the colour of the controller in charge
    scene/<body>/<geom>           a scene object's geoms (sim.scenes; bodies outside the robot),
                                  posed from the qpos of the whole scene
    target                        gripper target (arm frame command -> world)
    arrows/vx, arrows/wz          command arrows: 0.5 m per m/s, 0.5 m per rad/s
    arrows/contact_<link>         arm link contact forces: 0.01 m per N (hidden under 0.5 N)

Recording: `start_recording()` makes every `update()` also write a frame of keyframes (50 fps,
the control rate), streamed to a temporary file (hybrid.recording: constant memory, at most
`record_seconds` of sim time); `save_html(path)` writes `static_html()` of the scene with the
recording as meshcat's animation command, a self-contained file (the viewer's JavaScript
inlined) that replays offline.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.sim.layout import CMD_GRIPPER_POS
from wlm.sim.observation import arm_frame_to_world
from wlm.sim.scene_geometry import SceneGeometry, quat_xyzw

IN_CHARGE_COLORS = {  # rgba of the base box per controller in charge
    "policy": (0.20, 0.70, 0.35, 1.0),
    "wbc": (0.95, 0.55, 0.10, 1.0),
    "wbc_arm": (0.85, 0.80, 0.15, 1.0),  # the policy balances, the WBC holds the arm
}


@dataclass(frozen=True)
class ViewerConfig:
    velocity_arrow_scale: float = 0.5  # [m per m/s] and [m per rad/s]
    force_arrow_scale: float = 0.01  # [m per N]
    force_arrow_max: float = 0.5  # [m]
    force_visible_min: float = 0.5  # [N]
    arrow_radius: float = 0.008  # [m]
    target_radius: float = 0.02  # [m]
    fps: int = 50  # recording frame rate (the control rate)
    record_seconds: float | None = 300.0  # [s] sim time a recording keeps (None: no cap)
    # follow: shift the scene and the grid by -base xy each frame, so that the orbit controls
    # (which look at the origin) keep the robot in view while the grid slides under it
    follow: bool = True
    # the camera sits here (three.js frame, y up)
    camera_position: tuple[float, float, float] = (1.6, 1.0, 1.6)  # [m]


def _rgba_to_hex(rgba) -> int:
    r, g, b = (int(round(255 * c)) for c in rgba[:3])
    return (r << 16) | (g << 8) | b


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _transform(R=None, p=None, scale=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if scale is not None:
        T[:3, :3] = T[:3, :3] @ np.diag(scale)
    if p is not None:
        T[:3, 3] = p
    return T


def _rotation_y_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +y (meshcat's cylinder axis) onto the unit vector `direction`."""
    y = np.array([0.0, 1.0, 0.0])
    d = direction / np.linalg.norm(direction)
    v, c = np.cross(y, d), float(y @ d)
    if c < -1 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


class RobotViewer:
    """Draws one world of a BatchedWorld in meshcat; `update()` once per control step."""

    def __init__(self, vis, model=None, spec: RobotSpec = DEFAULT_SPEC, env: int = 0,
                 config: ViewerConfig | None = None):
        """model: the world's MuJoCo model (`world.model`; None: the robot alone)."""
        self.vis, self.spec, self.env = vis, spec, env
        self.cfg = config or ViewerConfig()
        self.geometry = SceneGeometry(model, spec)
        self.links, self.objects = self.geometry.links, self.geometry.objects
        self.mount = np.array(spec.params.arm_mount_xyz)
        self.recording = None
        self.frame = 0
        self._sent: dict[str, object] = {}
        self._build()

    # ---- scene -------------------------------------------------------------------------------
    def _build(self) -> None:
        import meshcat.geometry as g

        root = self.vis
        root["robot"].delete()
        for link in self.links:
            for geom in link.geoms:
                color = {"color": _rgba_to_hex(geom.rgba), "opacity": geom.rgba[3]}
                R = _rpy_matrix(geom.rpy)
                if link.name == "base":  # drawn per controller in charge, below
                    continue
                self._add_geom(f"robot/{link.name}/{geom.name}", geom, R, color, g)
        base = self.spec.link("base").geoms[0]
        for who, rgba in IN_CHARGE_COLORS.items():
            path = f"robot/base/in_charge_{who}"
            self._add_geom(path, base, _rpy_matrix(base.rpy),
                           {"color": _rgba_to_hex(rgba), "opacity": 1.0}, g)
        root["target"]["shape"].set_object(
            g.Sphere(self.cfg.target_radius),
            g.MeshPhongMaterial(color=0xE03030, opacity=0.6, transparent=True))
        self._arrow_object("arrows/vx", 0x2060FF, g)
        self._arrow_object("arrows/wz", 0x9040E0, g)
        for name in self.spec.arm_links:
            self._arrow_object(f"arrows/contact_{name}", 0xFF2020, g)
        self._build_objects(g)
        self.show_in_charge("wbc")
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", list(self.cfg.camera_position))

    def _build_objects(self, g) -> None:
        """The scene objects' geoms (box, capsule, cylinder)."""
        self.vis["scene"].delete()
        for name, geom, R, rgba in self.geometry.object_geoms():
            self._add_geom(f"scene/{name}/{geom.name}", geom, R,
                           {"color": _rgba_to_hex(rgba), "opacity": rgba[3]}, g)

    def _add_geom(self, path: str, geom, R: np.ndarray, color: dict, g) -> None:
        mat = g.MeshPhongMaterial(color=color["color"], opacity=color["opacity"],
                                  transparent=color["opacity"] < 1.0)
        node = self.vis[path]
        to_z = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # meshcat y axis -> geom z
        if geom.kind == "box":
            node.set_transform(_transform(R, geom.pos))
            node["shape"].set_object(g.Box([2 * s for s in geom.size]), mat)
        elif geom.kind == "cylinder":
            node.set_transform(_transform(R @ to_z, geom.pos))
            node["shape"].set_object(g.Cylinder(2 * geom.size[1], geom.size[0]), mat)
        elif geom.kind == "capsule":
            r, h = geom.size
            node.set_transform(_transform(R @ to_z, geom.pos))
            node["shape"].set_object(g.Cylinder(2 * h, r), mat)
            for end, sign in (("cap_a", 1.0), ("cap_b", -1.0)):
                node[end].set_transform(_transform(p=(0.0, sign * h, 0.0)))
                node[end]["shape"].set_object(g.Sphere(r), mat)
        else:
            raise ValueError(f"the viewer cannot draw geom kind {geom.kind!r} ({geom.name})")

    def _arrow_object(self, path: str, color: int, g) -> None:
        """A unit arrow along +y from the origin: shaft 0..0.85, head 0.85..1 (scaled per frame)."""
        mat = g.MeshPhongMaterial(color=color)
        r = self.cfg.arrow_radius
        node = self.vis[path]
        node["shaft"].set_transform(_transform(p=(0.0, 0.425, 0.0)))
        node["shaft"]["shape"].set_object(g.Cylinder(0.85, r), mat)
        node["head"].set_transform(_transform(p=(0.0, 0.925, 0.0)))
        node["head"]["shape"].set_object(g.Cylinder(0.15, radiusTop=0.0, radiusBottom=2.5 * r), mat)

    # ---- per frame ---------------------------------------------------------------------------
    def _pose(self, path: str, R: np.ndarray, p, scale=(1.0, 1.0, 1.0)) -> None:
        p = np.asarray(p, float)
        key = (tuple(np.round(R, 6).ravel()), tuple(np.round(p, 6)), tuple(np.round(scale, 6)))
        if self._sent.get(path) != key:
            self._sent[path] = key
            self.vis[path].set_transform(_transform(R, p, scale))
        if self.recording is not None:
            name = self.vis[path].path.lower()
            self.recording.key(name, "position", "vector3", p, self.frame)
            self.recording.key(name, "quaternion", "quaternion", quat_xyzw(R), self.frame)
            self.recording.key(name, "scale", "vector3", scale, self.frame)

    def _visible(self, path: str, visible: bool) -> None:
        if self._sent.get(path + "#visible") != visible:
            self._sent[path + "#visible"] = visible
            self.vis[path].set_property("visible", bool(visible))
        if self.recording is not None:
            self.recording.key(self.vis[path].path.lower(), "visible", "boolean", bool(visible),
                               self.frame)

    def _arrow(self, path: str, origin, vector, min_length: float = 1e-3) -> None:
        vector = np.asarray(vector, float)
        length = float(np.linalg.norm(vector))
        visible = length >= min_length
        self._visible(path, visible)
        if visible:
            self._pose(path, _rotation_y_to(vector), origin, (1.0, length, 1.0))

    def show_in_charge(self, who: str) -> None:
        """Colour the base by the controller in charge (a key of IN_CHARGE_COLORS)."""
        if who not in IN_CHARGE_COLORS:
            raise ValueError(f"unknown controller {who!r}; one of {sorted(IN_CHARGE_COLORS)}")
        for name in IN_CHARGE_COLORS:
            self._visible(f"robot/base/in_charge_{name}", name == who)

    def update(self, qpos: np.ndarray, commands: np.ndarray, in_charge: str,
               arm_contact_force: np.ndarray | None = None) -> None:
        """Draw one frame of the chosen world.

        qpos [nq]: MuJoCo qpos of the world (of the whole scene, objects included, when the
        model is a scene); commands [8]: vx, wz, gripper target (arm frame),
        rotvec; in_charge: a key of IN_CHARGE_COLORS; arm_contact_force [n_arm_links, 3] N, world frame.
        """
        poses = self.geometry.poses(qpos)
        objects = set(self.objects)
        for name, T in poses.items():
            self._pose(f"{'scene' if name in objects else 'robot'}/{name}", T[:3, :3], T[:3, 3])
        self.show_in_charge(in_charge)
        base_p, base_R = poses["base"][:3, 3], poses["base"][:3, :3]
        yaw = float(np.arctan2(base_R[1, 0], base_R[0, 0]))
        target = arm_frame_to_world(np.asarray(commands[CMD_GRIPPER_POS], float)[None], base_p[None],
                                    np.array([yaw]), self.mount)[0]
        self._pose("target", np.eye(3), target)
        if self.cfg.follow:
            shift = (-float(base_p[0]), -float(base_p[1]), 0.0)
            self._pose("/meshcat", np.eye(3), shift)
            self._pose("/Grid", np.eye(3), shift)
        heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        top = base_p + np.array([0.0, 0.0, 0.12])
        s = self.cfg.velocity_arrow_scale
        self._arrow("arrows/vx", top, s * float(commands[0]) * heading)
        self._arrow("arrows/wz", top, s * float(commands[1]) * np.array([0.0, 0.0, 1.0]))
        if arm_contact_force is not None:
            for name, f in zip(self.spec.arm_links, np.asarray(arm_contact_force, float)):
                mag = float(np.linalg.norm(f))
                vec = f / max(mag, 1e-9) * min(self.cfg.force_arrow_max,
                                               self.cfg.force_arrow_scale * mag)
                if mag < self.cfg.force_visible_min:
                    vec = np.zeros(3)
                self._arrow(f"arrows/contact_{name}", self.geometry.position(name), vec)
        if self.recording is not None:
            self.recording.end_frame(self.frame)
            self.frame += 1

    # ---- recording ---------------------------------------------------------------------------
    def start_recording(self) -> None:
        from .recording import StreamingRecording

        if self.recording is not None:
            self.recording.close()
        self.recording = StreamingRecording(self.cfg.fps, self.cfg.record_seconds)
        self.frame = 0

    def _scene_html(self, timeout_ms: int = 3000) -> str:
        """The server's static HTML of the scene; a RuntimeError if it does not answer in
        `timeout_ms` (drawing commands wait less: this reply is the viewer's whole page)."""
        import zmq

        sock = getattr(getattr(self.vis, "window", None), "zmq_socket", None)
        old = sock.getsockopt(zmq.RCVTIMEO) if sock is not None else None
        try:
            if sock is not None:
                sock.setsockopt(zmq.RCVTIMEO, timeout_ms)
            return self.vis.static_html()
        except zmq.Again:
            raise RuntimeError(f"the meshcat server did not send the scene in {timeout_ms} ms: "
                               "no replay written") from None
        finally:
            if sock is not None:
                sock.setsockopt(zmq.RCVTIMEO, old)

    def save_html(self, path: str | Path, repetitions: int = 1) -> Path:
        """Write the self-contained HTML replay of the recording (atomically): the scene, then
        the animation as one more of meshcat's base64 drawing commands."""
        import base64

        from wlm.learning.atomic_files import atomic_write

        if self.recording is None:
            raise RuntimeError("nothing recorded: call start_recording() before the run")
        html = self._scene_html()  # the scene as it stands, without the animation
        data = base64.b64encode(self.recording.set_animation_bytes(repetitions=repetitions))
        anchor = html.index("var viewer = new MeshCat.Viewer(")
        end = html.index("</script>", anchor)
        # as meshcat.servers.zmqserver.create_command writes it, in bytes: tens of MB of text
        # would cost a second more as a str
        parts = [html[:end].encode(), b'\nfetch("data:application/octet-binary;base64,', data,
                 b'")\n    .then(res => res.arrayBuffer())\n    .then(buffer => '
                 b"viewer.handle_command_bytearray(new Uint8Array(buffer)));\n",
                 html[end:].encode()]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: f.writelines(parts))
        return path
