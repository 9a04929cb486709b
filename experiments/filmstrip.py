"""A filmstrip of one task episode: frames rendered offscreen at evenly spaced times, one PNG.

The frames come from MuJoCo's renderer (headless through EGL or OSMesa, like the gripper camera)
with a free camera that follows the robot's base from behind and to its side.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class FilmstripConfig:
    frames: int = 5
    every_s: float = 1.5  # [s] of simulated time between frames (the last frame is the end)
    width: int = 400  # [px]
    height: int = 300  # [px]
    distance: float = 2.2  # [m] camera to its look-at point
    azimuth: float = 40.0  # [deg] view direction from the robot's heading (0: from behind)
    elevation: float = -20.0  # [deg]
    lookat_ahead: float = 0.5  # [m] look-at point ahead of the base, where the object is
    lookat_height: float = 0.45  # [m]


class FilmstripRecorder:
    """An on_step hook (sim.tasks.episode.run_episode) that keeps the scene's full qpos every
    `every_s` seconds and at the end; `save` renders them side by side."""

    def __init__(self, cfg: FilmstripConfig = FilmstripConfig()):
        self.cfg = cfg
        self.model = None
        self.snapshots: list[tuple[float, np.ndarray]] = []
        self.last: tuple[float, np.ndarray] | None = None
        self.t = 0.0

    def __call__(self, world, operator) -> None:
        self.model = world.model
        self.t += world.control_dt
        qpos = np.array(world.full_qpos[0])
        self.last = (self.t, qpos)
        due = len(self.snapshots) * self.cfg.every_s
        if len(self.snapshots) < self.cfg.frames - 1 and self.t + 1e-9 >= due:
            self.snapshots.append((self.t, qpos))

    def frames(self) -> list[tuple[float, np.ndarray]]:
        """(time [s], RGB image) of each kept snapshot and of the last step."""
        import mujoco

        if self.model is None:
            raise RuntimeError("the recorder saw no step; run an episode with on_step=recorder")
        shots = self.snapshots + ([self.last] if self.last is not None else [])
        data = mujoco.MjData(self.model)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        c = self.cfg
        cam.distance, cam.elevation = c.distance, c.elevation
        out = []
        with mujoco.Renderer(self.model, c.height, c.width) as renderer:
            for t, qpos in shots:
                data.qpos[:] = qpos
                mujoco.mj_forward(self.model, data)
                base = data.qpos[:3]
                w, x, y, z = data.qpos[3:7]
                heading = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])
                heading /= max(np.linalg.norm(heading), 1e-9)
                cam.lookat[:] = [*(base[:2] + c.lookat_ahead * heading), c.lookat_height]
                cam.azimuth = np.degrees(np.arctan2(heading[1], heading[0])) + c.azimuth
                renderer.update_scene(data, cam)
                out.append((t, renderer.render().copy()))
        return out

    def save(self, path: Path, title: str) -> Path:
        import matplotlib.pyplot as plt

        from .plots import save_figure

        shots = self.frames()
        fig, axes = plt.subplots(1, len(shots), figsize=(2.6 * len(shots), 2.3))
        for ax, (t, image) in zip(np.atleast_1d(axes), shots):
            ax.imshow(image)
            ax.set_title(f"t = {t:.1f} s", fontsize=9)
            ax.axis("off")
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        return save_figure(fig, Path(path), dpi=90)
