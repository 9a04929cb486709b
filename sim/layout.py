"""Observation and action layouts: the one place that defines order, frames, units and scaling.

Frames used here:
- world: z up, the ground plane at z = 0.
- body: the base frame (x forward, y left, z up, moving with the base).
- yaw: world-aligned frame turned by the base's yaw only (gravity stays along -z).
- arm frame: the yaw frame with its origin at the base origin plus the nominal arm mount offset
  (base frame coordinates); gripper positions and targets are given in it, so that one target
  means one reach wherever the robot stands.

Observations are in SI units, unscaled (scale 1): the policy side normalises them.
"""

from __future__ import annotations

from dataclasses import dataclass

from wlm.robot_description import DEFAULT_SPEC


@dataclass(frozen=True)
class Field:
    name: str
    size: int
    unit: str
    doc: str


OBS_FIELDS: tuple[Field, ...] = (
    Field("base_height", 1, "m", "base frame origin above the ground (world z)"),
    Field("base_lin_vel_body", 3, "m/s", "base origin linear velocity in the body frame"),
    Field("base_ang_vel_body", 3, "rad/s", "base angular velocity in the body frame"),
    Field("projected_gravity_body", 3, "1", "unit gravity direction in the body frame (R)"),
    Field("leg_q", 4, "rad", "l_hip, l_knee, r_hip, r_knee"),
    Field("leg_qd", 4, "rad/s", "l_hip, l_knee, r_hip, r_knee"),
    Field("wheel_qd", 2, "rad/s", "l_wheel, r_wheel (positive rolls forwards)"),
    Field("arm_q", 6, "rad", "arm_j1 .. arm_j6"),
    Field("arm_qd", 6, "rad/s", "arm_j1 .. arm_j6"),
    Field("gripper_pos_arm", 3, "m", "grasp point in the arm frame"),
    Field("gripper_rotvec_yaw", 3, "rad", "grasp frame orientation in the yaw frame, rotation vector"),
    Field("cmd_vx", 1, "m/s", "commanded forward speed (yaw frame x)"),
    Field("cmd_wz", 1, "rad/s", "commanded yaw rate"),
    Field("cmd_gripper_pos_arm", 3, "m", "gripper target position in the arm frame"),
    Field("cmd_gripper_rotvec_yaw", 3, "rad", "gripper target orientation in the yaw frame"),
    Field("vx_error_integral", 1, "m", "integral over the episode of forward speed - cmd_vx "
          "(yaw frame), clipped (sim.observation.CommandErrorIntegral)"),
    Field("wz_error_integral", 1, "rad", "integral over the episode of yaw rate - cmd_wz, clipped"),
)


def _slices(fields: tuple[Field, ...]) -> dict[str, slice]:
    out, start = {}, 0
    for f in fields:
        out[f.name] = slice(start, start + f.size)
        start += f.size
    return out


OBS_SLICES: dict[str, slice] = _slices(OBS_FIELDS)
OBS_DIM: int = sum(f.size for f in OBS_FIELDS)
assert OBS_DIM == 48, OBS_DIM  # the paper's 46 entries and the two command-error integrals

# The 12-d action: 6 wheel-leg joint torques [Nm], then 6 arm joint position targets [rad]
# that a PD inside the physics step (MuJoCo position actuators, torque-limited) tracks.
TORQUE_JOINTS: tuple[str, ...] = (*DEFAULT_SPEC.leg_joints, *DEFAULT_SPEC.wheel_joints)
ARM_TARGET_JOINTS: tuple[str, ...] = DEFAULT_SPEC.arm_joints
ACTION_NAMES: tuple[str, ...] = (*TORQUE_JOINTS, *ARM_TARGET_JOINTS)
ACTION_DIM: int = len(ACTION_NAMES)
TORQUE_SLICE = slice(0, len(TORQUE_JOINTS))
ARM_SLICE = slice(len(TORQUE_JOINTS), ACTION_DIM)
assert ACTION_DIM == 12

# Command vector layout held by the world (observed at cmd_*): vx [m/s], wz [rad/s], gripper
# target position (arm frame) [m], gripper target rotation vector (yaw frame) [rad].
CMD_VX, CMD_WZ = 0, 1
CMD_GRIPPER_POS = slice(2, 5)
CMD_GRIPPER_ROTVEC = slice(5, 8)
CMD_DIM = 8
# the paper's velocity command ranges: vx [m/s], wz [rad/s] (the wheels top out near 1.6 m/s)
PAPER_VX_RANGE = (-2.0, 2.0)
PAPER_WZ_RANGE = (-0.5, 0.5)

# the paper's gripper test box [m], arm frame (docs/design.md): the protocol's targets, teleop's
# reachable range and the default target at its centre
TEST_BOX_CENTER: tuple[float, float, float] = (0.25, 0.0, 0.15)
TEST_BOX_SIZE: tuple[float, float, float] = (0.25, 0.2, 0.35)  # full extents
