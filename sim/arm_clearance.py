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

from wlm.robot_description import RobotSpec
from wlm.robot_description.collision_spheres import ArmSpheres
from wlm.robot_description.state_mapping import quat_wxyz_to_matrix

from .sensors import sensor_slice


class ArmClearance:
    """`clearance(sensordata [B, nsensordata]) -> [B]` [m]."""

    def __init__(self, model: mujoco.MjModel, spec: RobotSpec):
        self.spheres = ArmSpheres(spec)
        self.links = [(sensor_slice(model, f"{n}_pos_base"), sensor_slice(model, f"{n}_quat_base"))
                      for n in self.spheres.links]

    def __call__(self, sensordata: np.ndarray) -> np.ndarray:
        sd = np.atleast_2d(sensordata)
        return self.spheres.clearance([quat_wxyz_to_matrix(sd[:, q]) for _, q in self.links],
                                      [sd[:, p] for p, _ in self.links])
