"""What a viewer draws, read from the MuJoCo model: the scene objects' geoms and every drawn
body's world pose for a qpos, so that viewers above sim/ never touch the engine.

The robot's own geoms come from the robot description (`RobotSpec` links); a scene's objects
(bodies with geoms that are not the robot's, the world's floor aside) come from the model.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.loaders import load_mujoco
from wlm.robot_description.spec import Geom

_KINDS = {int(mujoco.mjtGeom.mjGEOM_BOX): "box", int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
          int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder"}


def quat_xyzw(R: np.ndarray) -> list[float]:
    """The unit quaternion (x, y, z, w) of a rotation matrix (three.js order)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


class SceneGeometry:
    """The drawn bodies of a model (robot links with geoms, then scene objects) and their poses.

    model: a MuJoCo model of the robot or of a scene holding it (None: the robot alone)."""

    def __init__(self, model=None, spec: RobotSpec = DEFAULT_SPEC):
        self.model = model if model is not None else load_mujoco()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.links = [link for link in spec.links if link.geoms]
        robot = {link.name for link in spec.links}
        self.objects = [m.body(b).name for b in range(1, m.nbody)
                        if m.body(b).name not in robot and m.body_geomnum[b]]
        self._ids = {n: m.body(n).id for n in [link.name for link in self.links] + self.objects}

    def object_geoms(self) -> list[tuple[str, Geom, np.ndarray, tuple[float, ...]]]:
        """(body, geom in its body frame, the geom's rotation [3x3], rgba) of every box, capsule
        and cylinder of the scene objects; other kinds are not drawn."""
        m, out = self.model, []
        for name in self.objects:
            b = m.body(name).id
            for k in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]):
                kind = _KINDS.get(int(m.geom_type[k]))
                if kind is None:
                    continue
                size = tuple(float(s) for s in m.geom_size[k][:3 if kind == "box" else 2])
                R = np.zeros(9)
                mujoco.mju_quat2Mat(R, m.geom_quat[k])
                geom = Geom(m.geom(k).name or f"geom{k}", kind, size, tuple(m.geom_pos[k]))
                out.append((name, geom, R.reshape(3, 3), tuple(float(c) for c in m.geom_rgba[k])))
        return out

    def poses(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        """World poses (4x4) of the drawn bodies at this qpos (the whole scene's)."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        out = {}
        for name, i in self._ids.items():
            T = np.eye(4)
            T[:3, :3] = self.data.xmat[i].reshape(3, 3)
            T[:3, 3] = self.data.xpos[i]
            out[name] = T
        return out

    def position(self, name: str) -> np.ndarray:
        """[3] m: the body's world position at the last `poses` call."""
        return self.data.xpos[self.model.body(name).id].copy()
