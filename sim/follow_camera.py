"""Offscreen pictures of a world from a camera that follows the robot's base.

MuJoCo's renderer, headless through EGL or OSMesa like the gripper camera; the free camera looks
at a point ahead of the base from behind and to its side, so the object the robot works on is in
view. Callers above sim/ hand it qpos snapshots and get RGB images back.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class FollowCamera:
    width: int = 400  # [px]
    height: int = 300  # [px]
    distance: float = 2.2  # [m] camera to its look-at point
    azimuth: float = 40.0  # [deg] view direction from the robot's heading (0: from behind)
    elevation: float = -20.0  # [deg]
    lookat_ahead: float = 0.5  # [m] look-at point ahead of the base, where the object is
    lookat_height: float = 0.45  # [m]

    def render(self, model, qposes: list[np.ndarray]) -> list[np.ndarray]:
        """[height, width, 3] uint8 RGB of each full-scene qpos of `model` (a world's model)."""
        data = mujoco.MjData(model)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.distance, cam.elevation = self.distance, self.elevation
        out = []
        with mujoco.Renderer(model, self.height, self.width) as renderer:
            for qpos in qposes:
                data.qpos[:] = qpos
                mujoco.mj_forward(model, data)
                base = data.qpos[:3]
                w, x, y, z = data.qpos[3:7]
                heading = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])
                heading /= max(np.linalg.norm(heading), 1e-9)
                cam.lookat[:] = [*(base[:2] + self.lookat_ahead * heading), self.lookat_height]
                cam.azimuth = np.degrees(np.arctan2(heading[1], heading[0])) + self.azimuth
                renderer.update_scene(data, cam)
                out.append(renderer.render().copy())
        return out
