"""Layered whole-body controller: wheel-inverted-pendulum LQR with traction control,
inverse-dynamics QP, arm IK QP with chassis clearance.

Public API:
- `WbcConfig` (wbc.config): every gain, weight, limit and solver bound.
- `WholeBodyController` (wbc.controller): `compute(q, v, vx, wz, gripper_pos_arm,
  gripper_rotvec_yaw=None) -> action [12]`, `reset()`, `counters`, `info`, `timing_summary()`.

wbc reads the robot from Pinocchio and never touches the physics engine; the batched worlds
of sim/ close its loop (sim.protocol), and its own tests one raw MuJoCo world
(tests/wbc_mujoco_loop.py).
"""

from .config import WbcConfig
from .controller import StepInfo, WholeBodyController
from .fallback import FaultCounters

__all__ = ["FaultCounters", "StepInfo", "WbcConfig", "WholeBodyController"]
