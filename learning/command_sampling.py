"""Per-episode velocity commands for training (the RL env and the cloning rollouts share it).

vx ~ U(vx_range) [m/s] and wz ~ U(wz_range) [rad/s]; then a share `still_fraction` of the
episodes stands still (both zero) and a share `turn_fraction` turns on the spot (vx = 0, wz
kept). Uniform draws alone almost never give vx = 0 with a yaw rate, one of the paper's three
test cases: a clone trained without them drifts backwards there at about 6 cm/s. A share of 0
draws nothing, so the stream of the other draws is unchanged.
"""

from __future__ import annotations

import numpy as np


def sample_velocity_commands(rng: np.random.Generator, n: int, vx_range: tuple[float, float],
                             wz_range: tuple[float, float], still_fraction: float = 0.0,
                             turn_fraction: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(vx [n] [m/s], wz [n] [rad/s]) for `n` new episodes."""
    for name, f in (("still_fraction", still_fraction), ("turn_fraction", turn_fraction)):
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"{name} must lie in [0, 1], got {f}")
    vx = rng.uniform(*vx_range, n)
    wz = rng.uniform(*wz_range, n)
    if still_fraction > 0:
        still = rng.random(n) < still_fraction
        vx[still], wz[still] = 0.0, 0.0
    if turn_fraction > 0:
        vx[rng.random(n) < turn_fraction] = 0.0
    return vx, wz
