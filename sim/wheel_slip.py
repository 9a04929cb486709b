"""Wheel slip: how fast each wheel's rim moves against the ground under its hub [m/s].

Rolling without slip, the rim speed r * (spin about the axle) equals the hub's speed along the
wheel's heading (the horizontal direction perpendicular to its axle). The difference is the slip:
positive when the wheel spins faster than it travels forwards (driving on ice), negative when it
skids (braking). Inputs are world-frame, as MuJoCo's frame sensors give them.
"""

from __future__ import annotations

import numpy as np


def wheel_heading(axis_world: np.ndarray) -> np.ndarray:
    """[..., 3] unit horizontal direction a wheel rolls to under positive spin about its axle."""
    a = np.asarray(axis_world, float)
    h = np.stack([a[..., 1], -a[..., 0], np.zeros_like(a[..., 0])], -1)  # axis x world z
    return h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-9)


def wheel_slip(hub_vel_world: np.ndarray, ang_vel_world: np.ndarray, axis_world: np.ndarray,
               radius: float) -> np.ndarray:
    """[...] rim speed - hub speed [m/s] per wheel, from [..., 3] world-frame hub velocity,
    wheel angular velocity and axle direction (positive spin rolls the wheel forwards)."""
    rim = radius * np.einsum("...i,...i->...", ang_vel_world, axis_world)
    hub = np.einsum("...i,...i->...", hub_vel_world, wheel_heading(axis_world))
    return rim - hub
