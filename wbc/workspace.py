"""Reachable-workspace clamp for gripper targets (arm frame, see sim/layout.py).

The reachable set is approximated as a spherical shell about the shoulder (j2, `shoulder_height`
above the arm frame origin), radius in [reach_min, reach_max], cut by a floor plane
z >= target_z_min and a plane x >= target_x_min in front of the body. Targets outside are moved
to the nearest point of that set; the first clamp warns once per controller.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .config import WbcConfig


class WorkspaceClamp:
    def __init__(self, cfg: WbcConfig):
        self.cfg = cfg
        self.shoulder = np.array([0.0, 0.0, cfg.shoulder_height])
        self.warned = False
        self.clamped = 0  # how many targets were moved

    def __call__(self, p: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        p = np.asarray(p, dtype=float)
        out = p.copy()
        for _ in range(3):  # the shell and the planes: alternate projections settle fast
            before = out.copy()
            out[2] = max(out[2], cfg.target_z_min)
            out[0] = max(out[0], cfg.target_x_min)
            r = out - self.shoulder
            n = math.sqrt(float(r @ r))
            if n > cfg.reach_max:
                out = self.shoulder + r * (cfg.reach_max / n)
            elif n < cfg.reach_min:
                if n < 1e-9:
                    r, n = np.array([1.0, 0.0, 0.0]), 1.0
                out = self.shoulder + r * (cfg.reach_min / n)
            if np.array_equal(out, before):  # inside the set: later passes change nothing
                break
        diff = out - p
        moved = math.sqrt(float(diff @ diff)) > 1e-9
        if moved:
            self.clamped += 1
            if not self.warned:
                self.warned = True
                # one fixed text, so Python shows it once per process however many controllers
                warnings.warn("a gripper target lies outside the reachable workspace and was "
                              "clamped to the nearest reachable point (counted as "
                              "target_clamped in the controller's counters)", RuntimeWarning,
                              stacklevel=2)
        return out
