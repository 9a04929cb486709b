"""A filmstrip of one task episode: frames rendered offscreen at evenly spaced times, one PNG.

The frames come from sim.follow_camera (MuJoCo's renderer, headless) with a camera that follows
the robot's base from behind and to its side.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wlm.sim.follow_camera import FollowCamera


@dataclass(frozen=True)
class FilmstripConfig:
    frames: int = 5
    every_s: float = 1.5  # [s] of simulated time between frames (the last frame is the end)
    camera: FollowCamera = field(default_factory=FollowCamera)


class FilmstripRecorder:
    """An on_step hook (tasks.episode.run_episode) that keeps the scene's full qpos every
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
        if self.model is None:
            raise RuntimeError("the recorder saw no step; run an episode with on_step=recorder")
        shots = self.snapshots + ([self.last] if self.last is not None else [])
        images = self.cfg.camera.render(self.model, [qpos for _, qpos in shots])
        return [(t, image) for (t, _), image in zip(shots, images)]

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
