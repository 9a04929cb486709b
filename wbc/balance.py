"""Reduced-model layer: the planar wheel-inverted pendulum and its discrete LQR, plus yaw rate.

Model (sagittal plane, yaw frame): a body of mass M [kg], pitch inertia I [kg m^2] about its CoM,
CoM at distance l [m] from the axle, on wheels of total mass m_w, total spin inertia J_w and
rotor armature J_a (on the relative wheel angle), radius r. Coordinates: x [m] wheel travel,
theta [rad] lean of the axle->CoM line from vertical (+ forwards). The input tau [Nm] is the sum
of both wheel joint torques (on the wheels, reacting on the body). Linearised about upright:

    [m_w + J_w/r^2 + J_a/r^2 + M,   M l - J_a/r ] [xdd]   [0        ]   [ 1/r ]
    [M l - J_a/r,             M l^2 + I + J_a   ] [tdd] = [M g l tht] + [ -1  ] tau

All of M, l, I come from the full Pinocchio model at the current configuration
(`wbc.model.Kinematics`), so the gains follow the arm and any payload. The speed state is the
axle's ground speed, not wheel odometry: on slippery ground odometry reads a spinning wheel as
speed, and the LQR answered that with more torque until the robot fell (friction 0.3: 94 % of
episodes with odometry, 33 % on ground speed, 0 % with the traction bound of `wbc.traction`).

Yaw: I_z wz_dot = (track / r) d, with left = tau/2 - d, right = tau/2 + d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import WbcConfig
from .model import Kinematics
from .traction import TractionLimit


@dataclass(frozen=True)
class PendulumParams:
    body_mass: float  # [kg]
    com_height: float  # [m] axle -> body CoM
    pitch_inertia: float  # [kg m^2] about the body CoM
    wheel_mass: float  # [kg] both wheels
    wheel_inertia: float  # [kg m^2] both wheels' spin inertia
    wheel_armature: float  # [kg m^2] both wheel rotors (relative angle)
    wheel_radius: float  # [m]
    yaw_inertia: float  # [kg m^2] whole robot about the vertical
    track: float  # [m]

    def as_vector(self) -> tuple[float, float, float, float]:
        """The figures that drift with the configuration (the gains are re-solved on them)."""
        return (self.body_mass, self.com_height, self.pitch_inertia, self.yaw_inertia)


def params_from_kinematics(kin: Kinematics, wheel_mass: float, wheel_inertia: float,
                           wheel_armature: float, wheel_radius: float) -> PendulumParams:
    r = wheel_radius
    # yaw: the wheels spin oppositely when turning in place, adding J_w (track/2r)^2 each
    yaw = kin.yaw_inertia + (wheel_inertia + wheel_armature) * (kin.track / (2 * r)) ** 2
    return PendulumParams(kin.body_mass, kin.body_com_height, kin.body_pitch_inertia, wheel_mass,
                          wheel_inertia, wheel_armature, r, yaw, kin.track)


def pendulum_continuous(p: PendulumParams, g: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, B) of state (x, theta, xdot, thetadot), input total wheel torque."""
    A, BE = pendulum_continuous_with_offset(p, g)
    return A, BE[:, :1]


def pendulum_continuous_with_offset(p: PendulumParams, g: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, [B E]): inputs the total wheel torque and a pitch torque d [Nm] on the
    body (an untold payload or CoM shift: M g l theta + d is the body's gravity torque)."""
    r, M, l, Ja = p.wheel_radius, p.body_mass, p.com_height, p.wheel_armature
    Mm = np.array([[p.wheel_mass + (p.wheel_inertia + Ja) / r**2 + M, M * l - Ja / r],
                   [M * l - Ja / r, M * l * l + p.pitch_inertia + Ja]])
    Minv = np.linalg.inv(Mm)
    G = Minv @ np.array([[0.0, 0.0], [0.0, M * g * l]])  # acceleration per (x, theta)
    A = np.zeros((4, 4))
    A[0:2, 2:4] = np.eye(2)
    A[2:4, 0:2] = G
    B = np.zeros((4, 2))
    B[2:4, 0] = Minv @ np.array([1.0 / r, -1.0])
    B[2:4, 1] = Minv @ np.array([0.0, 1.0])
    return A, B


def yaw_continuous(p: PendulumParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, B) of state (integral of wz error, wz error), input differential torque."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [p.track / (p.wheel_radius * p.yaw_inertia)]])
    return A, B


# The two solvers below are small pure-numpy routines on purpose: scipy's expm and
# solve_discrete_are wake OpenBLAS's thread pool, which on this 2-core machine stalled the
# control loop for ~50 ms after every relinearisation. Tests check them against scipy.
def expm_small(M: np.ndarray, order: int = 12) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = np.abs(M).sum(axis=1).max()
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    X = M / (2.0**s)
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, order + 1):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def discretise(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (the action is held for dt)."""
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = A, B
    E = expm_small(blk * dt)
    return E[:n, :n], E[:n, n:]


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
               tol: float = 1e-10, max_iter: int = 60) -> np.ndarray:
    """Stabilising solution of the discrete algebraic Riccati equation.

    From the stable eigenvectors of the symplectic matrix (one 2n x 2n eigendecomposition,
    a quarter of the doubling's time at n = 4, as numpy's per-call cost dominates at this
    size); where that is ill-posed (A singular, no clean split of the eigenvalues about the
    unit circle), by structure-preserving doubling. Raises RuntimeError when neither works."""
    P = _dare_by_eigenvectors(A, B, Q, R)
    return P if P is not None else _dare_by_doubling(A, B, Q, R, tol, max_iter)


def _dare_by_eigenvectors(A, B, Q, R) -> np.ndarray | None:
    n = A.shape[0]
    try:
        G = B @ np.linalg.solve(R, B.T)
        AiT = np.linalg.inv(A).T
        Z = np.block([[A + G @ AiT @ Q, -G @ AiT], [-AiT @ Q, AiT]])
        w, V = np.linalg.eig(Z)
        stable = np.abs(w) < 1.0
        if stable.sum() != n:
            return None
        U = V[:, stable]
        P = np.linalg.solve(U[:n].T, U[n:].T).T.real  # U2 U1^-1
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(P).all():
        return None
    return 0.5 * (P + P.T)


def _dare_by_doubling(A, B, Q, R, tol: float, max_iter: int) -> np.ndarray:
    """Structure-preserving doubling; quadratic convergence."""
    n = A.shape[0]
    I = np.eye(n)
    Ak, Gk, Hk = A.copy(), B @ np.linalg.solve(R, B.T), Q.copy()
    for _ in range(max_iter):
        W = I + Gk @ Hk
        WA = np.linalg.solve(W, Ak)
        WG = np.linalg.solve(W, Gk)
        H_next = Hk + Ak.T @ Hk @ WA
        Gk = Gk + Ak @ WG @ Ak.T
        Ak = Ak @ WA
        done = np.abs(H_next - Hk).max() <= tol * max(1.0, np.abs(H_next).max())
        Hk = H_next
        if done:
            return 0.5 * (Hk + Hk.T)
    raise RuntimeError("discrete Riccati doubling did not converge (unstabilisable model?)")


def dlqr(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Discrete LQR gain K (u = -K x)."""
    P = solve_dare(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


class PitchOffsetEstimator:
    """A constant pitch torque d [Nm] on the body, from the one-step prediction error of the
    pendulum's lean, speed and lean rate: each step takes `cfg.offset_gain` of the least-squares
    correction (a first-order filter of ~control_dt / offset_gain). Balancing to the upright
    that d calls for (lean = -d / (M g l)) removes the steady speed error that an untold payload
    or a CoM shift gives a balance loop built on the nominal model.

    It learns only from steps the linear model explains: none with a wheel slipping or at its
    torque bound, or with the lean rate or speed error beyond `cfg.offset_gate_*` (a push and
    its recovery are no offset; learning from them made the robot fall after 15 N s pushes in
    54 % of the episodes instead of 25 %)."""

    def __init__(self, cfg: WbcConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.offset = 0.0  # [Nm]
        self._prev: tuple[np.ndarray, float] | None = None

    def trusted(self, lean_rate: float, speed_error: float) -> bool:
        c = self.cfg
        return abs(lean_rate) <= c.offset_gate_lean_rate and abs(speed_error) <= c.offset_gate_speed

    def update(self, Ad: np.ndarray, Bd: np.ndarray, Ed: np.ndarray, state: np.ndarray,
               trusted: bool = True) -> float:
        """state [4] (x, lean, speed, lean rate) measured now; returns the offset [Nm]."""
        if self._prev is not None and trusted:
            prev, u = self._prev
            e = (state - (Ad @ prev + Bd * u + Ed * self.offset))[1:]  # x is not measured
            E = Ed[1:]
            lim = self.cfg.offset_max
            step = self.cfg.offset_gain * float(E @ e / (E @ E))
            self.offset = min(max(self.offset + step, -lim), lim)
        self._state = np.asarray(state, float)
        return self.offset

    def applied(self, total_torque: float, trusted: bool = True) -> None:
        """The total wheel torque [Nm] applied after this step's update; an untrusted step (a
        wheel slipping or at its bound) teaches nothing about the next."""
        self._prev = (self._state, float(total_torque)) if trusted else None

    def lean_equilibrium(self, p: PendulumParams, g: float) -> float:
        """[rad] the lean at which the body's gravity torque cancels the offset."""
        return -self.offset / (p.body_mass * g * p.com_height)


@dataclass
class BalanceOutput:
    wheel_torque: np.ndarray  # [2] left, right [Nm], within the traction limit
    total_torque: float  # [Nm] sagittal LQR output before splitting
    diff_torque: float  # [Nm]
    state: np.ndarray  # [4] sagittal LQR state


class BalanceController:
    """Sagittal LQR (balance + forward speed) and yaw-rate LQR; keeps its own references.

    `compute(kin, vx_cmd, wz_cmd)` returns wheel torques; the LQR gains are re-solved when the
    pendulum parameters drift by more than `cfg.lqr_relinearize_tol` (at most once per
    `cfg.lqr_min_period` steps).
    """

    def __init__(self, cfg: WbcConfig, wheel_mass: float, wheel_inertia: float,
                 wheel_armature: float, wheel_radius: float):
        self.cfg = cfg
        self._wheel = (wheel_mass, wheel_inertia, wheel_armature, wheel_radius)
        self.params: PendulumParams | None = None
        self.K = np.zeros((1, 4))
        self.K_yaw = np.zeros((1, 2))
        self.Ad = self.Bd = None
        self.relinearizations = 0
        self._since_update = 0
        self.traction = TractionLimit(cfg)
        self.estimator = PitchOffsetEstimator(cfg)
        self.reset()

    def reset(self) -> None:
        self.traction.reset()
        self.estimator.reset()
        self.last_wheel_torque = np.zeros(2)
        self.pos_err = 0.0
        self.yaw_int = 0.0
        self.vx_ref = 0.0
        self.wz_ref = 0.0

    def relinearize(self, params: PendulumParams) -> None:
        cfg = self.cfg
        A, BE = pendulum_continuous_with_offset(params, cfg.gravity)
        Ad, BEd = discretise(A, BE, cfg.control_dt)
        self.Ad, self.Bd, self.Ed = Ad, BEd[:, :1], BEd[:, 1]
        self.K = dlqr(self.Ad, self.Bd, np.diag(cfg.lqr_q), np.array([[cfg.lqr_r]]))
        Ay, By = yaw_continuous(params)
        Ayd, Byd = discretise(Ay, By, cfg.control_dt)
        self.K_yaw = dlqr(Ayd, Byd, np.diag(cfg.yaw_lqr_q), np.array([[cfg.yaw_lqr_r]]))
        self.params = params
        self.relinearizations += 1
        self._since_update = 0

    def forget_gains(self) -> None:
        """The next step re-solves both LQRs at the pendulum it measures (a robot another
        controller drove may stand at another height than the gains were solved for)."""
        self.params = None

    def maybe_relinearize(self, kin: Kinematics) -> None:
        self.relinearize_if_drifted(params_from_kinematics(kin, *self._wheel))

    def relinearize_if_drifted(self, p: PendulumParams) -> None:
        self._since_update += 1
        if self.params is None:
            self.relinearize(p)
            return
        if self._since_update < self.cfg.lqr_min_period:
            return
        drift = max(abs(new - old) / abs(old)
                    for new, old in zip(p.as_vector(), self.params.as_vector()))
        if drift > self.cfg.lqr_relinearize_tol:
            self.relinearize(p)

    def closed_loop_eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.Ad - self.Bd @ self.K)

    def sagittal_torque(self, x: np.ndarray, bound: np.ndarray) -> float:
        """[Nm] total wheel torque for state x; `bound` [2] the wheels' traction bounds."""
        return float(-(self.K @ x)[0])

    def compute(self, kin: Kinematics, vx_cmd: float, wz_cmd: float) -> BalanceOutput:
        return type(self).compute_batch([self], kin.as_batch(), np.array([vx_cmd], float),
                                        np.array([wz_cmd], float))[0]

    @staticmethod
    def compute_batch(balances: list["BalanceController"], kin: Kinematics, vx_cmd: np.ndarray,
                      wz_cmd: np.ndarray) -> list[BalanceOutput]:
        """`compute` for a batch of worlds, each balance keeping its own references, gains and
        traction bounds; kin with a leading world axis, vx_cmd [B] [m/s], wz_cmd [B] [rad/s]."""
        first = balances[0]
        cfg, dt, B = first.cfg, first.cfg.control_dt, len(balances)
        # gains: re-solved per world where its pendulum drifted
        mw, Jw, Ja, r = first._wheel
        yaw_inertia = kin.yaw_inertia + (Jw + Ja) * (kin.track / (2 * r)) ** 2
        for i, bal in enumerate(balances):
            bal.relinearize_if_drifted(PendulumParams(
                float(kin.body_mass[i]), float(kin.body_com_height[i]),
                float(kin.body_pitch_inertia[i]), mw, Jw, Ja, r, float(yaw_inertia[i]),
                float(kin.track[i])))
        # the speed reference moves towards the command within the acceleration bound
        vx_ref = np.array([bal.vx_ref for bal in balances])
        dv_max = cfg.vx_accel_max * dt
        vx_cmd = np.minimum(np.maximum(vx_cmd, -cfg.vx_max), cfg.vx_max)
        vx_ref += np.minimum(np.maximum(vx_cmd - vx_ref, -dv_max), dv_max)
        ev = kin.forward_speed - vx_ref
        pos_err = np.minimum(np.maximum(np.array([bal.pos_err for bal in balances]) + ev * dt,
                                        -cfg.position_error_max), cfg.position_error_max)
        lean_eq = np.zeros(B)
        if cfg.offset_gain > 0:  # off (the default): nothing of it on the control path
            for i, bal in enumerate(balances):
                # the estimator sees speed, not speed error: a moving reference is no disturbance
                physical = np.array([0.0, kin.lean[i], kin.forward_speed[i], kin.lean_rate[i]])
                bal.estimator.update(bal.Ad, bal.Bd.ravel(), bal.Ed, physical,
                                     bal.estimator.trusted(kin.lean_rate[i], ev[i]))
                lean_eq[i] = bal.estimator.lean_equilibrium(bal.params, cfg.gravity)
        # the LQR state (integrated speed error [m], lean from the offset's upright [rad],
        # speed error [m/s], lean rate [rad/s])
        x = np.stack([pos_err, kin.lean - lean_eq, ev, kin.lean_rate], axis=1)
        dw_max = cfg.wz_accel_max * dt
        wz_ref = np.array([bal.wz_ref for bal in balances])
        wz_ref += np.minimum(np.maximum(wz_cmd - wz_ref, -dw_max), dw_max)
        lim = TractionLimit.update_batch([bal.traction for bal in balances],
                                         kin.rim_speed - kin.hub_speed,
                                         np.array([bal.last_wheel_torque for bal in balances]))
        for i, bal in enumerate(balances):
            bal.vx_ref, bal.pos_err, bal.wz_ref = float(vx_ref[i]), float(pos_err[i]), float(wz_ref[i])
        if type(first).sagittal_torque is BalanceController.sagittal_torque:
            tau = -(np.array([bal.K[0] for bal in balances]) * x).sum(axis=1)
        else:  # a balance law of its own (the MPC), world by world
            tau = np.array([bal.sagittal_torque(x[i], lim[i]) for i, bal in enumerate(balances)])
        ew = kin.yaw_rate - wz_ref
        yaw_int = np.minimum(np.maximum(np.array([bal.yaw_int for bal in balances]) + ew * dt,
                                        -cfg.yaw_integral_max), cfg.yaw_integral_max)
        K_yaw = np.array([bal.K_yaw[0] for bal in balances])
        d = -(K_yaw[:, 0] * yaw_int + K_yaw[:, 1] * ew)
        # [B, 2] balance first, then yaw in what is left
        half = np.minimum(np.maximum(0.5 * tau[:, None], -lim), lim)
        room = (lim - np.abs(half)).min(axis=1)
        d = np.minimum(np.maximum(d, -room), room)
        wheel = half + np.stack([-d, d], axis=1)
        out = []
        for i, bal in enumerate(balances):
            bal.yaw_int = float(yaw_int[i])
            bal.last_wheel_torque = wheel[i]
            if cfg.offset_gain > 0:
                free = (not bal.traction.slipping.any()
                        and bool(np.all(np.abs(half[i]) < lim[i] - 1e-9)))
                bal.estimator.applied(float(wheel[i].sum()), free)
            out.append(BalanceOutput(wheel[i], float(tau[i]), float(d[i]), x[i]))
        return out
