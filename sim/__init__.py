"""Batched MuJoCo worlds at the 50 Hz control rate, behind a backend-neutral interface."""

from .config import ResetConfig, SimConfig
from .layout import ACTION_DIM, ACTION_NAMES, OBS_DIM, OBS_FIELDS, OBS_SLICES
from .world import BatchedWorld, Signals, WorldState


def make_world(config: SimConfig | None = None, backend: str = "mujoco", **kwargs) -> BatchedWorld:
    """The batched world of the named backend (only "mujoco" exists today)."""
    if backend == "mujoco":
        from .mujoco_world import MujocoWorld

        return MujocoWorld(config, **kwargs)
    raise ValueError(f"unknown sim backend {backend!r}; available: 'mujoco'")


__all__ = ["ACTION_DIM", "ACTION_NAMES", "BatchedWorld", "OBS_DIM", "OBS_FIELDS", "OBS_SLICES",
           "ResetConfig", "SimConfig", "Signals", "WorldState", "make_world"]
