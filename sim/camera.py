"""An RGB camera on the gripper, rendered offscreen with MuJoCo's renderer.

Headless rendering needs an EGL or OSMesa GL context, chosen by the MUJOCO_GL environment
variable before mujoco is first imported (`wlm` and the tests set MUJOCO_GL=egl unless it is
set; Debian's libegl1 and libegl-mesa0, or libosmesa6 for MUJOCO_GL=osmesa).

The camera is fixed to the wrist's last link (`arm_link6`), behind the grasp point and above the
fingers, looking along the approach axis (the grasp frame's z); image up is the grasp frame's -x.
It renders from a world's full qpos (robot and objects) into its own MjData, so it reads the
world only through the `BatchedWorld` contract.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec

CAMERA_NAME = "gripper_camera"
# camera axes in the grasp frame: x_cam = -y, y_cam (image up) = -x, z_cam (looks along -z) = -z
_CAM_IN_GRASP = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class CameraConfig:
    width: int = 320  # [px]
    height: int = 240  # [px]
    fovy: float = 60.0  # [deg] vertical field of view
    back: float = 0.05  # [m] behind the grasp point along the approach axis (ahead of the palm)
    up: float = 0.04  # [m] above the fingers (along the grasp frame's -x)
    rate: float = 10.0  # [Hz] frames per second of simulated time
    # the software renderer's cost is the shadow map and multisampling (65 ms a frame at a
    # 4096 px map and 4 samples, 19 ms at 1024 and none; docs/tasks.md), not the image
    shadow_map_px: int = 1024  # [px] side of the light's shadow map
    multisamples: int = 0  # offscreen anti-aliasing samples per pixel

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise ValueError(f"CameraConfig: image of at least 8 x 8 px, got "
                             f"{self.width} x {self.height}")
        if not 1.0 < self.fovy < 170.0:
            raise ValueError(f"CameraConfig.fovy must lie in (1, 170) deg, got {self.fovy}")
        if self.rate <= 0:
            raise ValueError(f"CameraConfig.rate must be positive, got {self.rate}")
        if self.shadow_map_px < 1 or self.multisamples < 0:
            raise ValueError(f"CameraConfig: shadow_map_px must be >= 1 and multisamples >= 0, "
                             f"got {self.shadow_map_px} and {self.multisamples}")

    @property
    def focal(self) -> float:
        """[px] focal length (square pixels)."""
        return 0.5 * self.height / math.tan(math.radians(0.5 * self.fovy))


def add_gripper_camera(s: mujoco.MjSpec, cfg: CameraConfig,
                       robot: RobotSpec = DEFAULT_SPEC) -> None:
    """Fix the camera to the robot's last wrist link in MjSpec `s`."""
    site = s.site(robot.gripper_frame)
    if site is None:
        raise ValueError(f"no site {robot.gripper_frame!r} in the spec to put the camera by")
    R_site = np.zeros(9)
    mujoco.mju_quat2Mat(R_site, np.asarray(site.quat, float))
    R_site = R_site.reshape(3, 3)
    pos = np.asarray(site.pos, float) + R_site @ np.array([-cfg.up, 0.0, -cfg.back])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (R_site @ _CAM_IN_GRASP).reshape(9))
    site.parent.add_camera(name=CAMERA_NAME, pos=list(pos), quat=list(quat), fovy=cfg.fovy)


class GripperCamera:
    """Renders the gripper camera's RGB image of a model at a given full qpos. It sets the
    model's offscreen quality (`vis.quality`) to the config's before building its renderer."""

    def __init__(self, model: mujoco.MjModel, cfg: CameraConfig | None = None):
        self.cfg = cfg or CameraConfig()
        self.model = model
        self.camera = model.camera(CAMERA_NAME).id
        self.data = mujoco.MjData(model)
        model.vis.quality.shadowsize = self.cfg.shadow_map_px
        model.vis.quality.offsamples = self.cfg.multisamples
        try:
            self.renderer = mujoco.Renderer(model, self.cfg.height, self.cfg.width)
        except Exception as e:  # the GL backend's own error types differ
            raise RuntimeError(f"no offscreen GL context ({e}); set MUJOCO_GL=egl (libegl1, "
                               f"libegl-mesa0) or osmesa (libosmesa6) before mujoco is "
                               f"imported") from e

    def render(self, full_qpos: np.ndarray) -> np.ndarray:
        """[H, W, 3] uint8 image at `full_qpos` [nq]."""
        self.data.qpos[:] = full_qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position [3] [m], rotation [3, 3] camera to world) at the last render."""
        return (self.data.cam_xpos[self.camera].copy(),
                self.data.cam_xmat[self.camera].reshape(3, 3).copy())

    def ray(self, u: float, v: float, R: np.ndarray) -> np.ndarray:
        """[3] unit world direction through the pixel of column u and row v (indices, row 0 at
        the top; fractional for a centroid) of a camera turned by R (camera to world)."""
        c = self.cfg
        d_cam = np.array([(u + 0.5 - 0.5 * c.width) / c.focal,
                          -(v + 0.5 - 0.5 * c.height) / c.focal, -1.0])
        d = R @ d_cam
        return d / np.linalg.norm(d)

    def close(self) -> None:
        self.renderer.close()
