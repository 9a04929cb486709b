"""Tasks (weighted least-squares rows) and limits (constraint rows) of the two QPs.

Every task returns (A, b) with the cost w ||A z - b||^2; every limit returns rows of an equality
(A z = b) or an inequality (l <= C z <= u). The whole-body QP's decision vector is
z = (vdot [nv], f [6]): generalised accelerations in Pinocchio's convention and the two wheel
contact forces in the yaw frame (forward, lateral, vertical) [N]. The arm IK's decision vector
is the arm joint step dq [6] [rad].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DynamicsTerms:
    """Everything the whole-body tasks and limits read, for one state."""

    nv: int
    M: np.ndarray  # [nv, nv] joint-space inertia (with armature)
    h: np.ndarray  # [nv] Coriolis + gravity + passive damping
    Jc: np.ndarray  # [6, nv] wheel contact points, yaw-frame rows (fwd, lat, vert) per wheel
    contact_drift: np.ndarray  # [6] Jc_dot v
    q: np.ndarray
    v: np.ndarray
    R: np.ndarray  # base rotation (world <- body)
    R_yaw: np.ndarray  # world <- yaw
    base_height: float = 0.0  # [m] base origin above the ground
    height_rate: float = 0.0  # [m/s]
    roll: float = 0.0  # [rad] about the heading axis
    roll_rate: float = 0.0  # [rad/s]

    @property
    def nz(self) -> int:
        return self.nv + 6


# ---- base class -----------------------------------------------------------------------------
class Task:
    """A weighted least-squares objective; subclasses fill `rows`. A task reads the measured
    state from the `DynamicsTerms` it is given; only its target is set on it (`set_target`)."""

    def __init__(self, name: str, weight: float):
        self.name, self.weight = name, weight
        self._err = 0.0  # set by `rows`: the error the task asks the step to remove

    def rows(self, t: DynamicsTerms) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def error(self) -> float:
        """The last `rows` call's error (signed for scalar tasks, a norm otherwise)."""
        return float(self._err)


class BaseHeightTask(Task):
    """Base origin height above the ground: world z acceleration = kp (h* - h) - kd hdot."""

    def __init__(self, weight, kp, kd):
        super().__init__("base_height", weight)
        self.kp, self.kd = kp, kd
        self.target = 0.0  # [m]

    def set_target(self, height: float) -> None:
        self.target = float(height)

    def rows(self, t):
        A = np.zeros((1, t.nz))
        A[0, 0:3] = t.R[2, :]
        w, u = t.v[3:6], t.v[0:3]
        wxu = np.array([w[1] * u[2] - w[2] * u[1], w[2] * u[0] - w[0] * u[2],
                        w[0] * u[1] - w[1] * u[0]])
        drift = t.R[2, :] @ wxu
        self._err = self.target - t.base_height
        b = np.array([self.kp * self._err - self.kd * t.height_rate - drift])
        return A, b


class BaseRollTask(Task):
    """Base roll about the heading axis: angular acceleration = kp (0 - roll) - kd roll_rate."""

    def __init__(self, weight, kp, kd):
        super().__init__("base_roll", weight)
        self.kp, self.kd = kp, kd

    def rows(self, t):
        A = np.zeros((1, t.nz))
        A[0, 3:6] = t.R_yaw[:, 0] @ t.R
        self._err = -t.roll
        return A, np.array([self.kp * self._err - self.kd * t.roll_rate])


class JointPostureTask(Task):
    """Joint accelerations vdot[idx] = kp (q* - q) - kd qdot for scalar joints."""

    def __init__(self, name, weight, v_idx, q_idx, kp, kd):
        super().__init__(name, weight)
        self.v_idx, self.q_idx = np.asarray(v_idx), np.asarray(q_idx)
        self.kp, self.kd = kp, kd
        self.target = np.zeros(len(self.v_idx))
        self._A = None

    def set_target(self, q: np.ndarray) -> None:
        self.target = np.asarray(q, dtype=float)

    def rows(self, t):
        if self._A is None or self._A.shape[1] != t.nz:
            self._A = np.zeros((len(self.v_idx), t.nz))
            self._A[np.arange(len(self.v_idx)), self.v_idx] = 1.0
        e = self.target - t.q[self.q_idx]
        self._err = float(np.linalg.norm(e))
        return self._A, self.kp * e - self.kd * t.v[self.v_idx]


class Regularization(Task):
    """Tikhonov term on accelerations and contact forces (makes the coaxial wheels well posed)."""

    def __init__(self, accel_weight, force_weight):
        super().__init__("regularisation", 1.0)
        self.accel_weight, self.force_weight = accel_weight, force_weight

    def diag(self, t):
        d = np.full(t.nz, self.accel_weight)
        d[t.nv:] = self.force_weight
        return d


# ---- limits ------------------------------------------------------------------------------------
class FloatingBaseDynamics:
    """Equality: rows `rows` of M vdot + h = S^T tau + Jc^T f, with tau given on those rows."""

    def __init__(self, rows_idx):
        self.rows_idx = np.asarray(rows_idx)
        self.tau = np.zeros(len(self.rows_idx))
        self.n_rows = len(self.rows_idx)

    def set_torque(self, tau: np.ndarray) -> None:
        """The generalised forces given on these rows (zero on the floating base) [N, Nm]."""
        self.tau = np.asarray(tau, dtype=float)

    def equality(self, t):
        r = self.rows_idx
        A = np.hstack([t.M[r], -t.Jc[:, r].T])
        return A, self.tau - t.h[r]


class RollingContact:
    """Equality: wheel contact points do not accelerate (rolling without slip, flat ground).

    Hard rows: forward and vertical per wheel and the *mean* lateral row. The two wheels are
    coaxial, so their lateral rows are nearly parallel (docs/design.md: rank-deficient
    wheel tasks); their difference is left to `ContactLateralTask`, a stiff soft task.
    """

    n_rows = 5

    def equality(self, t):
        Jc, dr = t.Jc, t.contact_drift
        J = np.vstack([Jc[0], Jc[2], Jc[3], Jc[5], 0.5 * (Jc[1] + Jc[4])])
        b = -np.array([dr[0], dr[2], dr[3], dr[5], 0.5 * (dr[1] + dr[4])])
        return np.hstack([J, np.zeros((5, 6))]), b


class ContactLateralTask(Task):
    """Soft: equal lateral contact-point acceleration of both wheels (see RollingContact)."""

    def __init__(self, weight):
        super().__init__("contact_lateral", weight)

    def rows(self, t):
        A = np.zeros((1, t.nz))
        A[0, :t.nv] = t.Jc[1] - t.Jc[4]
        self._err = float(t.contact_drift[1] - t.contact_drift[4])  # [m/s^2]
        return A, -np.array([self._err])


class JointTorqueLimit:
    """Inequality: |tau_j| <= limit on the actuated rows, tau = M vdot + h - Jc^T f."""

    def __init__(self, rows_idx, limit):
        self.rows_idx, self.limit = np.asarray(rows_idx), np.asarray(limit, dtype=float)
        self.n_rows = len(self.rows_idx)

    def inequality(self, t):
        r = self.rows_idx
        C = np.hstack([t.M[r], -t.Jc[:, r].T])
        return C, -self.limit - t.h[r], self.limit - t.h[r]


class JointLimit:
    """Inequality on accelerations so that one control period ends inside position and speed
    limits: q + v dt + a dt^2 / 2 in [lo, hi], |v + a dt| <= vmax."""

    def __init__(self, v_idx, q_idx, lower, upper, vmax, dt, margin):
        self.v_idx, self.q_idx = np.asarray(v_idx), np.asarray(q_idx)
        self.lower, self.upper = np.asarray(lower) + margin, np.asarray(upper) - margin
        self.vmax, self.dt = np.asarray(vmax), dt
        self.n_rows = len(self.v_idx)

    def inequality(self, t):
        q, v, dt = t.q[self.q_idx], t.v[self.v_idx], self.dt
        lo = np.maximum(2 * (self.lower - q - v * dt) / dt**2, (-self.vmax - v) / dt)
        hi = np.minimum(2 * (self.upper - q - v * dt) / dt**2, (self.vmax - v) / dt)
        lo = np.minimum(lo, hi)  # already past a limit: allow only motion back inside
        C = np.zeros((len(self.v_idx), t.nz))
        C[np.arange(len(self.v_idx)), self.v_idx] = 1.0
        return C, lo, hi


class FrictionPyramid:
    """Inequality per wheel: f_z >= f_min and |f_lat| <= mu f_z (forward force is set by the
    wheel torque, which the balance layer keeps under the traction limit)."""

    n_rows = 6  # per wheel: f_z >= f_min, and the two faces of |f_lat| <= mu f_z

    def __init__(self, mu, f_min):
        self.mu, self.f_min = mu, f_min

    def inequality(self, t):
        C = np.zeros((self.n_rows, t.nz))
        for k in range(2):
            o = t.nv + 3 * k
            C[3 * k, o + 2] = 1.0
            C[3 * k + 1, o + 1], C[3 * k + 1, o + 2] = 1.0, -self.mu
            C[3 * k + 2, o + 1], C[3 * k + 2, o + 2] = -1.0, -self.mu
        big = 1e5  # [N] "unbounded" (huge bounds upset the infeasibility test)
        lo = np.array([self.f_min, -big, -big] * 2)
        hi = np.array([big, 0.0, 0.0] * 2)
        return C, lo, hi
