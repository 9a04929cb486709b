"""Where a named sensor of the MJCF (robot_description.mjcf) sits in MuJoCo's sensordata."""

from __future__ import annotations

import mujoco


def sensor_slice(model: mujoco.MjModel, name: str) -> slice:
    """The slice of sensordata that holds the named sensor's values (KeyError if none)."""
    s = model.sensor(name)
    return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))
