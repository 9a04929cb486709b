"""Tasks (weighted least-squares rows) and limits (constraint rows) of the two QPs.

Every task writes rows (A, b) with the cost w ||A z - b||^2; every limit writes rows of an
equality (A z = b) or an inequality (l <= C z <= u), each into its own block of matrices the QP
keeps (`fill`; `rows`, `equality` and `inequality` hand out a fresh copy). The whole-body QP's
decision vector is
z = (vdot [nv], f [6]): generalised accelerations in Pinocchio's convention and the two wheel
contact forces in the yaw frame (forward, lateral, vertical) [N]. The arm IK's decision vector
is the arm joint step dq [6] [rad].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DynamicsTerms:
    """Everything the whole-body tasks and limits read, for one state or, with a leading axis
    on every field, for a batch of worlds (the tasks and limits read both alike)."""

    nv: int
    M: np.ndarray  # [nv, nv] joint-space inertia (with armature)
    h: np.ndarray  # [nv] Coriolis + gravity + passive damping
    Jc: np.ndarray  # [6, nv] wheel contact points, yaw-frame rows (fwd, lat, vert) per wheel
    contact_drift: np.ndarray  # [6] Jc_dot v
    q: np.ndarray
    v: np.ndarray
    R: np.ndarray  # base rotation (world <- body)
    R_yaw: np.ndarray  # world <- yaw
    base_height: float | np.ndarray  # [m] base origin above the ground
    height_rate: float | np.ndarray  # [m/s]
    roll: float | np.ndarray  # [rad] about the heading axis
    roll_rate: float | np.ndarray  # [rad/s]
    D: np.ndarray  # [nv, nz] = [M, -Jc^T]: M vdot - Jc^T f = S^T tau - h

    @property
    def nz(self) -> int:
        return self.nv + 6

    _FIELDS = ("M", "h", "Jc", "contact_drift", "q", "v", "R", "R_yaw", "base_height",
               "height_rate", "roll", "roll_rate", "D")

    def world(self, i: int) -> "DynamicsTerms":
        """World i of a batch."""
        return DynamicsTerms(self.nv, *(getattr(self, name)[i] for name in self._FIELDS))

    def as_batch(self) -> "DynamicsTerms":
        """The same state as a batch of one world."""
        return DynamicsTerms(self.nv, *(np.asarray(getattr(self, name))[None]
                                        for name in self._FIELDS))


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])  # cyclic index shifts: a cross product


# ---- base class -----------------------------------------------------------------------------
class Task:
    """A weighted least-squares objective w ||A z - b||^2 of `n_rows` rows. A task reads the
    measured state from the `DynamicsTerms` it is given; only its target is set on it
    (`set_target`, one per world for a batch).

    `fill` writes the rows into a matrix the QP keeps from step to step (zero where the rows
    have no entries: each task owns its rows of it), so that the QP forms H and g from all
    tasks in one product; for a batch, A [B, rows, nz] and b [B, rows].
    """

    n_rows: int = 1

    def __init__(self, name: str, weight: float):
        self.name, self.weight = name, weight
        self._err = 0.0  # set by `fill`: the error the task asks the step to remove, per world

    def fill(self, A: np.ndarray, b: np.ndarray, t: DynamicsTerms) -> None:
        raise NotImplementedError

    def rows(self, t: DynamicsTerms) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) of one state, freshly allocated (with the targets last set)."""
        A, b = np.zeros((1, self.n_rows, t.nz)), np.empty((1, self.n_rows))
        self.fill(A, b, t.as_batch())
        return A[0], b[0]

    def errors(self) -> np.ndarray:
        """The last `fill` call's error per world (signed for scalar tasks, a norm otherwise)."""
        return np.atleast_1d(self._err)

    def error(self) -> float:
        """The last `fill` call's error (of its first world)."""
        return float(self.errors()[0])


class BaseHeightTask(Task):
    """Base origin height above the ground: world z acceleration = kp (h* - h) - kd hdot."""

    def __init__(self, weight, kp, kd):
        super().__init__("base_height", weight)
        self.kp, self.kd = kp, kd
        self.target = 0.0  # [m]

    def set_target(self, height) -> None:
        self.target = np.asarray(height, dtype=float)

    def fill(self, A, b, t):
        a = t.R[..., 2, :]
        A[..., 0, 0:3] = a  # base linear acceleration (body frame) along world z
        w, u = t.v[..., 3:6], t.v[..., 0:3]
        wxu = w[..., _NEXT] * u[..., _AFTER] - w[..., _AFTER] * u[..., _NEXT]  # w x u
        drift = (a * wxu).sum(axis=-1)
        self._err = self.target - t.base_height
        b[..., 0] = self.kp * self._err - self.kd * t.height_rate - drift


class BaseRollTask(Task):
    """Base roll about the heading axis: angular acceleration = kp (0 - roll) - kd roll_rate."""

    def __init__(self, weight, kp, kd):
        super().__init__("base_roll", weight)
        self.kp, self.kd = kp, kd

    def fill(self, A, b, t):
        # base angular acceleration (body frame) about the heading axis
        A[..., 0, 3:6] = (t.R_yaw[..., None, :, 0] @ t.R)[..., 0, :]
        self._err = -np.asarray(t.roll)
        b[..., 0] = self.kp * self._err - self.kd * t.roll_rate


class JointPostureTask(Task):
    """Joint accelerations vdot[idx] = kp (q* - q) - kd qdot for scalar joints."""

    def __init__(self, name, weight, v_idx, q_idx, kp, kd):
        super().__init__(name, weight)
        self.v_idx, self.q_idx = np.asarray(v_idx), np.asarray(q_idx)
        self.kp, self.kd = kp, kd
        self.n_rows = len(self.v_idx)
        self.target = np.zeros(self.n_rows)
        self._rows = np.arange(self.n_rows)

    def set_target(self, q: np.ndarray) -> None:
        self.target = np.asarray(q, dtype=float)

    def fill(self, A, b, t):
        A[..., self._rows, self.v_idx] = 1.0
        e = self.target - t.q[..., self.q_idx]
        self._err = np.sqrt((e * e).sum(axis=-1))
        np.subtract(self.kp * e, self.kd * t.v[..., self.v_idx], out=b)


class Regularization:
    """Tikhonov term on accelerations and contact forces (makes the coaxial wheels well posed)."""

    def __init__(self, accel_weight, force_weight):
        self.accel_weight, self.force_weight = accel_weight, force_weight

    def diag(self, nv: int) -> np.ndarray:
        """The Hessian's diagonal over z = (vdot [nv], f [6])."""
        d = np.full(nv + 6, self.accel_weight)
        d[nv:] = self.force_weight
        return d


# ---- limits ------------------------------------------------------------------------------------
class Limit:
    """Rows of a QP constraint; subclasses write them with `fill` into a kept matrix (zero where
    the rows have no entries: each limit owns its rows of it, which nothing else writes), with
    a leading world axis for a batch."""

    n_rows: int

    def equality(self, t: DynamicsTerms) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) of A z = b for one state, freshly allocated."""
        A, b = np.zeros((1, self.n_rows, t.nz)), np.empty((1, self.n_rows))
        self.fill(A, b, t.as_batch())
        return A[0], b[0]

    def inequality(self, t: DynamicsTerms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C, l, u) of l <= C z <= u for one state, freshly allocated."""
        C = np.zeros((1, self.n_rows, t.nz))
        lo, hi = np.empty((1, self.n_rows)), np.empty((1, self.n_rows))
        self.fill(C, lo, hi, t.as_batch())
        return C[0], lo[0], hi[0]


class FloatingBaseDynamics(Limit):
    """Equality: rows `rows` of M vdot + h = S^T tau + Jc^T f, with tau given on those rows."""

    def __init__(self, rows_idx):
        self.rows_idx = np.asarray(rows_idx)
        self.tau = np.zeros(len(self.rows_idx))
        self.n_rows = len(self.rows_idx)

    def set_torque(self, tau: np.ndarray) -> None:
        """The generalised forces given on these rows (zero on the floating base) [N, Nm]."""
        self.tau = np.asarray(tau, dtype=float)

    def fill(self, A, b, t):
        r = self.rows_idx
        A[...] = t.D[..., r, :]
        np.subtract(self.tau, t.h[..., r], out=b)


class RollingContact(Limit):
    """Equality: wheel contact points do not accelerate (rolling without slip, flat ground).

    Hard rows: forward and vertical per wheel and the *mean* lateral row. The two wheels are
    coaxial, so their lateral rows are nearly parallel (docs/design.md: rank-deficient
    wheel tasks); their difference is left to `ContactLateralTask`, a stiff soft task.
    """

    n_rows = 5
    _HARD = np.array([0, 2, 3, 5])  # forward and vertical rows of each wheel

    def fill(self, A, b, t):
        Jc, dr = t.Jc, t.contact_drift
        A[..., :4, :t.nv] = Jc[..., self._HARD, :]
        A[..., 4, :t.nv] = 0.5 * (Jc[..., 1, :] + Jc[..., 4, :])
        b[..., :4] = -dr[..., self._HARD]
        b[..., 4] = -0.5 * (dr[..., 1] + dr[..., 4])


class ContactLateralTask(Task):
    """Soft: equal lateral contact-point acceleration of both wheels (see RollingContact)."""

    def __init__(self, weight):
        super().__init__("contact_lateral", weight)

    def fill(self, A, b, t):
        np.subtract(t.Jc[..., 1, :], t.Jc[..., 4, :], out=A[..., 0, :t.nv])  # accelerations
        self._err = t.contact_drift[..., 1] - t.contact_drift[..., 4]  # [m/s^2]
        b[..., 0] = -self._err


class JointTorqueLimit(Limit):
    """Inequality: |tau_j| <= limit on the actuated rows, tau = M vdot + h - Jc^T f."""

    def __init__(self, rows_idx, limit):
        self.rows_idx, self.limit = np.asarray(rows_idx), np.asarray(limit, dtype=float)
        self.n_rows = len(self.rows_idx)

    def fill(self, C, lo, hi, t):
        r = self.rows_idx
        C[...] = t.D[..., r, :]
        h = t.h[..., r]
        np.subtract(-self.limit, h, out=lo)
        np.subtract(self.limit, h, out=hi)


class JointLimit(Limit):
    """Inequality on accelerations so that one control period ends inside position and speed
    limits: q + v dt + a dt^2 / 2 in [lo, hi], |v + a dt| <= vmax."""

    def __init__(self, v_idx, q_idx, lower, upper, vmax, dt, margin):
        self.v_idx, self.q_idx = np.asarray(v_idx), np.asarray(q_idx)
        self.lower, self.upper = np.asarray(lower) + margin, np.asarray(upper) - margin
        self.vmax, self.dt = np.asarray(vmax), dt
        self.n_rows = len(self.v_idx)
        self._rows = np.arange(self.n_rows)

    def fill(self, C, lo, hi, t):
        q, v, dt = t.q[..., self.q_idx], t.v[..., self.v_idx], self.dt
        low = np.maximum(2 * (self.lower - q - v * dt) / dt**2, (-self.vmax - v) / dt)
        np.minimum(2 * (self.upper - q - v * dt) / dt**2, (self.vmax - v) / dt, out=hi)
        np.minimum(low, hi, out=lo)  # already past a limit: allow only motion back inside
        C[..., self._rows, self.v_idx] = 1.0


class FrictionPyramid(Limit):
    """Inequality per wheel: f_z >= f_min and |f_lat| <= mu f_z (forward force is set by the
    wheel torque, which the balance layer keeps under the traction limit)."""

    n_rows = 6  # per wheel: f_z >= f_min, and the two faces of |f_lat| <= mu f_z
    _BIG = 1e5  # [N] "unbounded" (huge bounds upset the infeasibility test)

    def __init__(self, mu, f_min):
        self.mu, self.f_min = mu, f_min
        # rows over the forces (f_fwd, f_lat, f_z) of both wheels
        face = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, -mu], [0.0, -1.0, -mu]])
        self._C_force = np.kron(np.eye(2), face)
        self._lo = np.array([f_min, -self._BIG, -self._BIG] * 2)
        self._hi = np.array([self._BIG, 0.0, 0.0] * 2)

    def fill(self, C, lo, hi, t):
        C[..., :, t.nv:] = self._C_force
        lo[...], hi[...] = self._lo, self._hi
