"""The arm's clearance to the chassis from the model's sensors.

The MJCF reports the pose of each link that carries arm collision spheres in the base frame
(`<link>_pos_base`, `<link>_quat_base`, robot_description.mjcf); with the sphere model of
robot_description.collision_spheres that gives, per world, the smallest distance [m] of any
sphere to the chassis box (negative: inside it), the very figure the WBC's IK keeps above
`WbcConfig.chassis_clearance`.
"""

from __future__ import annotations

import mujoco
import numpy as np

from robot_description import RobotSpec
from robot_description.collision_spheres import arm_spheres, box_distance, sphere_links
from robot_description.state_mapping import quat_wxyz_to_matrix

from .sensors import sensor_slice


class ArmClearance:
    """`clearance(sensordata [B, nsensordata]) -> [B]` [m]."""

    def __init__(self, model: mujoco.MjModel, spec: RobotSpec):
        spheres = arm_spheres(spec)
        self.links = [
            (sensor_slice(model, f"{n}_pos_base"), sensor_slice(model, f"{n}_quat_base"),
             np.array([sp.centre for sp in spheres if sp.frame == n]),
             np.array([sp.radius for sp in spheres if sp.frame == n]))
            for n in sphere_links(spec)]
        self.box = (np.asarray(spec.params.base_box_center, float),
                    np.asarray(spec.params.base_half_size, float))

    def __call__(self, sensordata: np.ndarray) -> np.ndarray:
        sd = np.atleast_2d(sensordata)
        gaps = []
        for pos, quat, centres, radii in self.links:
            rot = quat_wxyz_to_matrix(sd[:, quat])  # [B, 3, 3] link to base
            p = sd[:, pos][:, None, :] + np.einsum("bij,kj->bki", rot, centres)
            gaps.append(box_distance(p, *self.box)[0] - radii)
        return np.concatenate(gaps, axis=1).min(axis=1)
