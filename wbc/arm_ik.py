"""Arm layer: differential inverse kinematics as a small QP, output as joint position targets.

Each control step runs `cfg.ik_iterations` steps from the previous joint target (the arm's
commanded configuration, kept here): with the base at its measured orientation (roll and pitch
matter: the target is given in the yaw-aligned arm frame), minimise

    w_p ||J_p dq - k e_p||^2 + w_o ||J_o dq - k e_o||^2 + w_post ||dq - (q_post - q)||^2
    + damping ||dq||^2,      q_lo <= q + dq <= q_hi,  |dq| <= speed limit * dt,
                             arm spheres clear of the chassis (wbc.clearance)

with J in the yaw frame. `position_error` / `orientation_error` hold the errors before the
last step. Errors: e_p [m] (clipped to `ik_step_max`), e_o = log(R* R^T) [rad].

Written here rather than on placo (`wbc.arm_ik_placo`, the `placo` preset, interchangeable): the
two track alike (nominal vx RMSE 0.0376 against 0.0373 m/s, gripper median 0.64 cm both), this
one lost one 1.5 kg episode of 48 where placo lost two, and placo's is 0.05 ms faster per step
(`wlm bench wbc`: 0.11 against 0.16 ms).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from .clearance import ChassisClearance
from .config import WbcConfig
from .model import LWA, Kinematics, RobotModel
from .qp import DenseQP


class ArmIK:
    def __init__(self, cfg: WbcConfig, rm: RobotModel, q_posture: np.ndarray):
        self.cfg, self.rm = cfg, rm
        self.data = rm.model.createData()
        self.q_posture = np.asarray(q_posture, dtype=float).copy()
        self.q_target = self.q_posture.copy()
        n = len(rm.arm_v)
        self.clearance = ChassisClearance(cfg, rm)
        k = self.clearance.n_rows
        # two kept solvers: box rows only while no arm sphere is near the chassis (the usual
        # case), and box + clearance rows; the IK QP is poorly conditioned, and idle extra rows
        # made its warm-started iterates (and so the targets, by up to 7e-4 rad) depend on
        # 1e-14 differences of the state
        self.solver = DenseQP(n, 0, n, cfg.qp_max_iter, cfg.qp_eps_abs, cfg.qp_time_limit,
                              cfg.qp_warm_start)
        self.solver_clear = DenseQP(n, 0, n + k, cfg.qp_max_iter, cfg.qp_eps_abs,
                                    cfg.qp_time_limit, cfg.qp_warm_start)
        self._I = np.eye(n)
        # per IK step: the joints' speed limits over the control period [rad]
        self.dq_max = rm.arm_velocity * cfg.ik_velocity_scale * cfg.control_dt / cfg.ik_iterations
        # position rows, then orientation rows; posture and damping on the diagonal
        self._task_weights = np.repeat([cfg.ik_position_weight, cfg.ik_orientation_weight],
                                       3)[:, None]
        self._H_diag = (cfg.ik_posture_weight + cfg.ik_damping) * np.eye(n)
        self._C = np.vstack([self._I, np.zeros((k, n))])
        self.position_error = np.zeros(3)
        self.orientation_error = np.zeros(3)
        self.failures = 0

    def reset(self, q_arm: np.ndarray | None = None) -> None:
        self.q_target = (self.q_posture if q_arm is None else np.asarray(q_arm, float)).copy()
        self.solver.reset()
        self.solver_clear.reset()

    def _fk(self, q_full: np.ndarray, kin: Kinematics):
        """(grasp point [3], rotation, Jacobian [6, n_arm] linear over angular) in the arm
        frame's axes (the yaw frame) at arm configuration q_full."""
        rm, m, d = self.rm, self.rm.model, self.data
        pin.computeJointJacobians(m, d, q_full)  # also the forward kinematics
        pin.updateFramePlacements(m, d)
        J = pin.getFrameJacobian(m, d, rm.grasp_frame, LWA)[:, rm.arm_v]
        p, R = rm.gripper_in_arm_frame(kin, d)
        n = J.shape[1]
        return p, R, (kin.R_yaw.T @ J.reshape(2, 3, n)).reshape(6, n)

    def step(self, q: np.ndarray, kin: Kinematics, p_target: np.ndarray,
             R_target: np.ndarray) -> bool:
        """Update `q_target` towards the gripper target; False if the IK QP failed."""
        cfg, rm = self.cfg, self.rm
        q_full = q.copy()
        n = len(self.q_target)
        k, step_max = cfg.ik_gain, cfg.ik_step_max
        ok = True
        for _ in range(cfg.ik_iterations):
            q_full[rm.arm_q] = self.q_target
            p, R, J = self._fk(q_full, kin)
            e_p = p_target - p
            e_o = pin.log3(R_target @ R.T)
            self.position_error, self.orientation_error = e_p, e_o  # before this step
            norm = math.sqrt(float(e_p @ e_p))
            if norm > step_max:
                e_p = e_p * (step_max / norm)
            wJ = self._task_weights * J
            H = J.T @ wJ + self._H_diag
            g = -(wJ.T @ np.concatenate((k * e_p, k * e_o))) \
                - (cfg.ik_posture_weight * k) * (self.q_posture - self.q_target)
            lo = np.maximum(rm.arm_q_lo - self.q_target, -self.dq_max)
            hi = np.minimum(rm.arm_q_hi - self.q_target, self.dq_max)
            np.minimum(lo, hi, out=lo)
            C_clear, lo_clear, hi_clear = self.clearance.rows(self.data)
            if self.clearance.live.any():
                self._C[n:] = C_clear
                res = self.solver_clear.solve(H, g, None, None, self._C,
                                              np.concatenate((lo, lo_clear)),
                                              np.concatenate((hi, hi_clear)))
            else:
                res = self.solver.solve(H, g, None, None, self._I, lo, hi)
            if not res.ok:
                ok = False
                self.failures += 1
                break
            q_new = self.q_target + res.z
            self.q_target = np.minimum(np.maximum(q_new, rm.arm_q_lo, out=q_new), rm.arm_q_hi,
                                       out=q_new)
        return ok
