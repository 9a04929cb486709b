"""Arm layer on placo: the same differential IK as `wbc.arm_ik.ArmIK`, as placo tasks.

placo's KinematicsSolver on the robot's URDF, with the floating base, legs, wheels and fingers
masked (they are measured, not solved for): a position task and an orientation task on the grasp
frame (soft, the weights of `WbcConfig.ik_*`), a joints task pulling towards the ready posture, a
regularisation task, joint and velocity limits, and placo's self-collision constraint on the
URDF's collision geometry (which keeps the arm off the chassis). As in `ArmIK`, each step moves
from the previous joint target towards `ik_gain` of the (clipped) error, with the base at its
measured pose, so the two are interchangeable behind `WbcConfig.ik_solver`.

The self-collision margin is `WbcConfig.chassis_clearance` (3 cm, as the QP's spheres keep;
placo's own default is 5 mm, with which the palm struck the chassis under payloads). With it,
`wlm eval -c wbc_placo -n 16 --seed 1` (48 episodes): nominal vx RMSE 0.0373 m/s, gripper
median 0.64 cm (the QP IK 0.0376, 0.64); 1 kg 0 falls; 1.5 kg 2 falls (the QP IK 1). The
default stays the QP IK: no better where it counts, and the 0.01-0.03 ms it saves per
world-step (`wlm bench wbc`, 16 worlds together: 0.05-0.07 against 0.07-0.09 ms) is within the
machine's spread of the whole step (0.28-0.36 ms).
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np
import pinocchio as pin

from wlm.robot_description.generate import URDF_PATH

from .config import WbcConfig
from .model import Kinematics, RobotModel

# the robot's joints that the arm IK does not move (measured each step instead)
_FROZEN_KINDS = ("leg_joints", "wheel_joints", "gripper_joints")
# self-collision pairs: the arm's outer links and fingers against the chassis. The legs are
# measured, not solved for, so a pair among them is a row with no free variable: their contact
# at the stance (thigh on shank, shank on tire) made every solve infeasible
_ARM_GEOMS = ("arm_link4", "arm_link6", "finger_l_link", "finger_r_link")
_CHASSIS_GEOMS = ("base",)


class PlacoArmIK:
    def __init__(self, cfg: WbcConfig, rm: RobotModel, q_posture: np.ndarray):
        import placo

        self.cfg, self.rm = cfg, rm
        self.q_posture = np.asarray(q_posture, dtype=float).copy()
        self.q_target = self.q_posture.copy()
        with _quiet_output():  # placo lists the legs' contacts at the stance on every load
            self.robot = placo.RobotWrapper(str(URDF_PATH))
        _keep_arm_chassis_pairs(self.robot.collision_model)
        if self.robot.model.nq != rm.nq:
            raise RuntimeError(f"placo's model has nq {self.robot.model.nq}, the WBC's {rm.nq}: "
                               "regenerate robot_description/models from the spec")
        s = self.solver = placo.KinematicsSolver(self.robot)
        s.mask_fbase(True)
        for kind in _FROZEN_KINDS:
            for name in getattr(rm.spec, kind):
                s.mask_dof(name)
        s.enable_joint_limits(True)
        s.enable_velocity_limits(True)
        s.dt = cfg.control_dt
        frame = rm.spec.gripper_frame
        self.position = s.add_position_task(frame, np.zeros(3))
        self.position.configure("gripper_position", "soft", cfg.ik_position_weight)
        self.orientation = s.add_orientation_task(frame, np.eye(3))
        self.orientation.configure("gripper_orientation", "soft", cfg.ik_orientation_weight)
        self.posture = s.add_joints_task()
        self.posture.set_joints(dict(zip(rm.spec.arm_joints, map(float, self.q_posture))))
        self.posture.configure("posture", "soft", cfg.ik_posture_weight)
        s.add_regularization_task(cfg.ik_damping)
        # the same clearance as the QP IK's spheres keep (placo's default margin is 5 mm)
        collisions = s.add_avoid_self_collisions_constraint()
        collisions.self_collisions_margin = cfg.chassis_clearance
        collisions.self_collisions_trigger = cfg.chassis_clearance + cfg.chassis_activation
        self.position_error = np.zeros(3)
        self.orientation_error = np.zeros(3)
        self.failures = 0
        # the frozen joints go into placo's state within their limits: placo keeps its joint
        # limits as hard rows for every joint, and a measured leg or finger a hair past its
        # limit (a gripper squeezing) made the QP infeasible
        frozen = [rm.model.joints[rm.model.getJointId(n)].idx_q
                  for kind in _FROZEN_KINDS for n in getattr(rm.spec, kind)
                  if rm.model.joints[rm.model.getJointId(n)].nq == 1]
        self._frozen_q = np.array(frozen, dtype=int)
        lo, hi = rm.model.lowerPositionLimit, rm.model.upperPositionLimit
        self._frozen_lo, self._frozen_hi = lo[self._frozen_q], hi[self._frozen_q]

    def reset(self, q_arm: np.ndarray | None = None) -> None:
        self.q_target = (self.q_posture if q_arm is None else np.asarray(q_arm, float)).copy()

    def step(self, q: np.ndarray, kin: Kinematics, p_target: np.ndarray,
             R_target: np.ndarray) -> bool:
        """Update `q_target` towards the gripper target (arm frame); False if placo failed."""
        cfg, rm, robot = self.cfg, self.rm, self.robot
        q_full = np.asarray(q, float).copy()
        q_full[rm.arm_q] = self.q_target
        q_full[self._frozen_q] = np.minimum(np.maximum(q_full[self._frozen_q], self._frozen_lo),
                                            self._frozen_hi)
        robot.state.q = q_full
        robot.update_kinematics()
        T = robot.get_T_world_frame(rm.spec.gripper_frame)
        R_yaw = kin.R_yaw
        p = R_yaw.T @ (T[:3, 3] - kin.p_base) - rm.arm_mount  # arm frame, as ArmIK
        R = R_yaw.T @ T[:3, :3]
        e_p, e_o = p_target - p, pin.log3(R_target @ R.T)
        self.position_error, self.orientation_error = e_p, e_o
        n = float(np.sqrt(e_p @ e_p))
        if n > cfg.ik_step_max:
            e_p = e_p * (cfg.ik_step_max / n)
        k = cfg.ik_gain
        self.position.target_world = T[:3, 3] + R_yaw @ (k * e_p)
        self.orientation.R_world_frame = R_yaw @ pin.exp3(k * e_o) @ R
        try:
            self.solver.solve(True)
        except RuntimeError:  # infeasible problem
            self.failures += 1
            return False
        q_new = np.asarray(robot.state.q)[rm.arm_q]
        if not np.isfinite(q_new).all():
            self.failures += 1
            return False
        self.q_target = np.minimum(np.maximum(q_new, rm.arm_q_lo), rm.arm_q_hi)
        return True


@contextlib.contextmanager
def _quiet_output():
    """Silence what C++ code writes to the process's stdout and stderr."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
    finally:
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)


def _keep_arm_chassis_pairs(collision_model) -> None:
    """Only the arm-versus-chassis pairs in placo's self-collision constraint."""
    ids = {g.name.rsplit("_", 1)[0]: k for k, g in enumerate(collision_model.geometryObjects)}
    collision_model.removeAllCollisionPairs()
    for a in _ARM_GEOMS:
        for b in _CHASSIS_GEOMS:
            collision_model.addCollisionPair(pin.CollisionPair(ids[a], ids[b]))
