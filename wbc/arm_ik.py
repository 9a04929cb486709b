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
one lost one 1.5 kg episode of 48 where placo lost two, and placo's is 0.01-0.03 ms faster per
world-step (`wlm bench wbc`, 16 worlds together: 0.05-0.07 against 0.07-0.09 ms).
"""

from __future__ import annotations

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

    def step(self, q: np.ndarray, kin: Kinematics, p_target: np.ndarray,
             R_target: np.ndarray) -> bool:
        """Update `q_target` towards the gripper target; False if the IK QP failed."""
        return bool(ArmIK.step_batch([self], np.asarray(q)[None], kin.R_yaw[None],
                                     np.asarray(kin.p_base)[None], np.asarray(p_target)[None],
                                     np.asarray(R_target)[None])[0])

    @staticmethod
    def step_batch(iks: list["ArmIK"], q: np.ndarray, R_yaw: np.ndarray, p_base: np.ndarray,
                   p_target: np.ndarray, R_target: np.ndarray) -> np.ndarray:
        """`step` for a batch of worlds, each IK from its own target and kept solvers: q [B, nq],
        R_yaw [B, 3, 3] and p_base [B, 3] of the measured base, p_target [B, 3] (arm frame),
        R_target [B, 3, 3]; returns ok [B]."""
        first = iks[0]
        cfg, rm = first.cfg, first.rm
        B, n = len(iks), len(first.q_target)
        k, step_max = cfg.ik_gain, cfg.ik_step_max
        m, arm_q, arm_v, grasp = rm.model, rm.arm_q, rm.arm_v, rm.grasp_frame
        ok = np.ones(B, dtype=bool)
        q_full = np.array(q, dtype=float)
        RyT = np.swapaxes(R_yaw, -1, -2)
        for _ in range(cfg.ik_iterations):
            # forward kinematics at each world's arm target (its IK's own Pinocchio data)
            J = np.empty((B, 6, n))
            p_grasp, R_grasp = np.empty((B, 3)), np.empty((B, 3, 3))
            G = len(first.clearance._groups)
            Rf, tf = np.empty((B, G, 3, 3)), np.empty((B, G, 3))
            Rb, pb = np.empty((B, 3, 3)), np.empty((B, 3))
            for i, ik in enumerate(iks):
                q_full[i, arm_q] = ik.q_target
                d = ik.data
                pin.computeJointJacobians(m, d, q_full[i])  # also the forward kinematics
                pin.updateFramePlacements(m, d)
                J[i] = pin.getFrameJacobian(m, d, grasp, LWA)[:, arm_v]
                oMg = d.oMf[grasp]
                p_grasp[i], R_grasp[i] = oMg.translation, oMg.rotation
                Rf[i], tf[i], Rb[i], pb[i] = ik.clearance.placements(d)
            # grasp point and rotation in the arm frame, the Jacobian's rows in the yaw frame
            p = (RyT @ (p_grasp - p_base)[..., None])[..., 0] - rm.arm_mount
            R = RyT @ R_grasp
            J = (RyT[:, None] @ J.reshape(B, 2, 3, n)).reshape(B, 6, n)
            e_p = p_target - p
            e_o = np.array([pin.log3(R_target[i] @ R[i].T) for i in range(B)])
            norm = np.sqrt((e_p * e_p).sum(axis=1))
            e_step = e_p * np.minimum(1.0, step_max / np.maximum(norm, 1e-300))[:, None]
            wJ = first._task_weights * J
            JT = np.swapaxes(J, 1, 2)
            H = JT @ wJ + first._H_diag
            q_t = np.array([ik.q_target for ik in iks])
            e = np.concatenate((k * e_step, k * e_o), axis=1)
            g = (-(np.swapaxes(wJ, 1, 2) @ e[..., None])[..., 0]
                 - (cfg.ik_posture_weight * k) * (first.q_posture - q_t))
            lo = np.maximum(rm.arm_q_lo - q_t, -first.dq_max)
            hi = np.minimum(rm.arm_q_hi - q_t, first.dq_max)
            np.minimum(lo, hi, out=lo)
            dist, p_sph, offsets = first.clearance.distances_batch(Rf, tf, Rb, pb)
            for i, ik in enumerate(iks):
                if not ok[i]:  # failed in an earlier iteration: keeps that one's errors
                    continue
                ik.position_error, ik.orientation_error = e_p[i], e_o[i]  # before this step
                C_clear, lo_clear, hi_clear = ik.clearance.rows_from(ik.data, dist[i], p_sph[i],
                                                                     offsets[i])
                if ik.clearance.live.any():
                    ik._C[n:] = C_clear
                    res = ik.solver_clear.solve(H[i], g[i], None, None, ik._C,
                                                np.concatenate((lo[i], lo_clear)),
                                                np.concatenate((hi[i], hi_clear)))
                else:
                    res = ik.solver.solve(H[i], g[i], None, None, ik._I, lo[i], hi[i])
                if not res.ok:
                    ok[i] = False
                    ik.failures += 1
                    continue
                ik.q_target = np.minimum(np.maximum(ik.q_target + res.z, rm.arm_q_lo),
                                         rm.arm_q_hi)
        return ok
