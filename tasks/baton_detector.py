"""Finding the baton in the gripper camera's image: a colour threshold, the blob's centroid and
its principal axes, and its range from the baton's known size.

The baton is the only saturated red thing in the scene. While the whole baton is in the image,
the rays through the blob's two ends along its long axis carry an upright segment of the
baton's known length (the runner holds it upright): its midpoint, by least squares, is the
estimate; this undoes perspective, which makes the nearer end look bigger and pulls the blob's
centroid towards it. Once the baton runs off the image's edge or is partly hidden by the
fingers, its range along the centroid's ray is the known diameter times the focal length over
the apparent diameter (a uniform strip w px wide has variance (w^2 - 1) / 12 across it); only
its horizontal position is then of use, the visible part's centre not being the baton's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wlm.sim.camera import GripperCamera


@dataclass(frozen=True)
class DetectorConfig:
    red_min: int = 40  # [0, 255] the red channel at least this
    red_ratio: float = 2.0  # red over each of green and blue at least this
    min_pixels: int = 8  # a smaller blob is no detection
    border: int = 1  # [px] a blob this near the image's edge counts as cut off
    cut_ratio: float = 1.2  # the range from the length this far past the diameter's: cut off


@dataclass
class Detection:
    position: np.ndarray  # [3] world [m] the baton's axis point seen
    pixels: int  # blob size
    centroid: tuple[float, float]  # (u, v) [px]
    range: float  # [m] along the ray
    by_length: bool  # range from the apparent length (else the diameter)


def baton_mask(image: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """[H, W] bool: the baton's colour."""
    rgb = image.astype(np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r >= cfg.red_min) & (r >= cfg.red_ratio * g) & (r >= cfg.red_ratio * b)


def detect(image: np.ndarray, camera: GripperCamera, cam_pos: np.ndarray, cam_rot: np.ndarray,
           radius: float, length: float, cfg: DetectorConfig | None = None,
           up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> Detection | None:
    """The baton (capsule of `radius` and end-to-end `length` [m], its axis along world `up`) in
    `image` taken from `cam_pos` [3] with rotation `cam_rot` [3, 3] (camera to world), or None."""
    cfg = cfg or DetectorConfig()
    mask = baton_mask(image, cfg)
    v, u = np.nonzero(mask)
    if len(u) < cfg.min_pixels:
        return None
    uc, vc = float(u.mean()), float(v.mean())
    spread, axes = np.linalg.eigh(np.cov(np.vstack([u - uc, v - vc])))  # across, along
    diameter_px = float(np.sqrt(12.0 * spread[0] + 1.0))
    h, w = mask.shape
    b = cfg.border
    f = camera.cfg.focal
    centre_ray = camera.ray(uc, vc, cam_rot)
    by_diameter = 2 * radius * f / diameter_px
    # the blob's two ends along its long axis (half a pixel out), back-projected: the upright
    # segment of the baton's length with its ends on those two rays
    t = (u - uc) * axes[0, 1] + (v - vc) * axes[1, 1]
    ends = [camera.ray(uc + (t.min() - 0.5) * axes[0, 1], vc + (t.min() - 0.5) * axes[1, 1],
                       cam_rot),
            camera.ray(uc + (t.max() + 0.5) * axes[0, 1], vc + (t.max() + 0.5) * axes[1, 1],
                       cam_rot)]
    if ends[0] @ up < ends[1] @ up:
        ends.reverse()  # top first
    a, bb = np.linalg.lstsq(np.column_stack([ends[0], -ends[1]]), length * up, rcond=None)[0]
    by_length = float(np.linalg.norm(0.5 * (a * ends[0] + bb * ends[1])))
    # cut off by the image's edge or hidden in part behind the fingers: the ends are not the
    # baton's, and the range from them comes out longer than the diameter's
    cut = bool(u.min() < b or v.min() < b or u.max() >= w - b or v.max() >= h - b
               or not (a > 0 and bb > 0) or by_length > cfg.cut_ratio * by_diameter)
    if cut:
        point = cam_pos + by_diameter * centre_ray  # the apparent width sizes the axis's range
        rng = by_diameter
    else:
        point = cam_pos + 0.5 * (a * ends[0] + bb * ends[1])
        rng = by_length
    return Detection(point, int(len(u)), (uc, vc), float(rng), not cut)
