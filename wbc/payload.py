"""The untold load in the gripper, estimated from the arm's own PD effort.

A point mass m [kg] at the grasp point adds m g J_z (the grasp frame's vertical Jacobian row,
arm columns, times g) to the torques the arm's position servos must give. The controller knows
those torques: it sent the targets and knows the servo law of the arm's actuators,
tau = kp (target - q) - kd qd. The residual of the arm rows of the model's dynamics,

    e = tau_pd - (M v_dot + h)_arm,     v_dot from the last two measured states,

is (m - m_hat) g J_z plus noise when the model already carries the estimate m_hat, so each step
takes `gain` of its least-squares correction. Fed back into the Pinocchio model
(`RobotModel.set_payload`), the estimate moves the centre of mass that the balance layer
stands over, the gravity the whole-body QP holds and the arm's feed-forward, wherever the arm
goes: with the true mass in the model the untold 1 kg costs vx RMSE 0.051 m/s instead of 0.185
(docs/design.md).
"""

from __future__ import annotations

import numpy as np

from .config import WbcConfig


class PayloadEstimator:
    """Mass [kg] at the grasp point; `update` once per control step, `applied` after it."""

    def __init__(self, cfg: WbcConfig, arm_effort: np.ndarray):
        self.cfg = cfg
        self.kp = np.asarray(cfg.arm_pd_kp, dtype=float)
        self.kd = np.asarray(cfg.arm_pd_kd, dtype=float)
        self.effort = np.asarray(arm_effort, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.mass = 0.0  # [kg]
        self.forget()

    def forget(self) -> None:
        """The next step's arm targets are not the ones `applied` saw (another controller drove
        the arm): skip one update instead of reading the difference as a load."""
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def servo_torque(self, target: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                     qd0: np.ndarray, qd1: np.ndarray) -> np.ndarray:
        """[Nm] the arm servos' mean torque over a step from (q0, qd0) to (q1, qd1)."""
        return self.kp * (target - 0.5 * (q0 + q1)) - self.kd * (0.5 * (qd0 + qd1))

    def update(self, q_arm: np.ndarray, qd_arm: np.ndarray, v: np.ndarray,
               M_arm: np.ndarray, h_arm: np.ndarray, jz_arm: np.ndarray) -> float:
        """One step of the estimate from the state now and the last step's targets.

        q_arm, qd_arm [6] measured arm angles [rad] and rates [rad/s]; v [nv] the whole
        velocity; M_arm [6, nv], h_arm [6] the model's (with the current estimate) mass-matrix
        rows and bias torques of the arm joints; jz_arm [6] the grasp point's vertical Jacobian
        row over the arm joints [m/rad]."""
        cfg = self.cfg
        if self._prev is not None:
            target, q0, qd0, v0 = self._prev
            tau = self.servo_torque(target, q0, q_arm, qd0, qd_arm)
            if (np.abs(tau) < self.effort).all():  # a saturated servo says nothing of its load
                residual = tau - (M_arm @ ((v - v0) / cfg.control_dt) + h_arm)
                phi = cfg.gravity * jz_arm
                pe, pp = float(phi @ residual), float(phi @ phi)
                step = pe / (pp + cfg.payload_regularization)
                # a load explains the residual along phi only: weight by how much of it lies
                # there, so arm swings and delays (residuals in every direction) teach little
                step *= pe * pe / (pp * float(residual @ residual) + 1e-12)
                self.mass = min(max(self.mass + cfg.payload_gain * step, 0.0), cfg.payload_max)
        self._state = (q_arm.copy(), qd_arm.copy(), v.copy())
        return self.mass

    def applied(self, target: np.ndarray) -> None:
        """The arm targets [rad] sent after this step's update (as the servos clamp them); after
        a step without an update (a fault path) the next one is skipped."""
        if self._state is None:
            self._prev = None
            return
        q, qd, v = self._state
        self._prev = (np.asarray(target, float).copy(), q, qd, v)
        self._state = None
