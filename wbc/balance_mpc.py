"""Balance as a constrained MPC on the wheel-inverted pendulum, with an online offset estimate.

The model is the pendulum of `wbc.balance` (same parameters, read from the full Pinocchio model
at the current configuration), written once as nonlinear planar dynamics in casadi, discretised
by RK4 over the control period, linearised about upright by casadi's automatic differentiation
and condensed over the horizon into one casadi Function (parameters -> QP matrices). proxsuite
solves the condensed QP each control step; only the first torque is applied.

- Cost: the LQR's Q and R over the horizon and the LQR's Riccati matrix as terminal cost, so
  with no constraint active the first move is the LQR's (tested).
- Constraints: the total wheel torque within the traction bound (hard); the wheels' speed
  relative to the body and the lean within their limits (soft, one slack with a heavy penalty,
  so that the QP is always feasible).
- Offset: the pitch torque of `wbc.balance.PitchOffsetEstimator` (an untold payload, a CoM
  shift) moves the upright it regulates to, and the lean bound with it.

When the QP fails (or its solve is slower than `mpc_time_limit`) the LQR of `wbc.balance` acts
for that step, on the same state.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .balance import BalanceController, PendulumParams, solve_dare
from .config import WbcConfig
from .qp import DenseQP

N_STATE = 4  # (integrated speed error [m], lean [rad], speed error [m/s], lean rate [rad/s])


def pendulum_rhs() -> ca.Function:
    """Nonlinear planar wheel-inverted pendulum: (state, torque, offset, params) -> rate.

    state (x [m], theta [rad], xdot [m/s], thetadot [rad/s]); params (M, l, I, m_w, J_w, J_a,
    r, g); the offset d [Nm] is a pitch torque on the body."""
    s, u, d = ca.SX.sym("s", 4), ca.SX.sym("u"), ca.SX.sym("d")
    p = ca.SX.sym("p", 8)
    M, l, I, mw, Jw, Ja, r, g = (p[i] for i in range(8))
    th, xd, thd = s[1], s[2], s[3]
    c = ca.cos(th)
    mass = ca.vertcat(ca.horzcat(mw + (Jw + Ja) / r**2 + M, M * l * c - Ja / r),
                      ca.horzcat(M * l * c - Ja / r, M * l * l + I + Ja))
    force = ca.vertcat(M * l * ca.sin(th) * thd**2 + u / r, M * g * l * ca.sin(th) - u + d)
    acc = ca.solve(mass, force)
    return ca.Function("pendulum_rhs", [s, u, d, p], [ca.vertcat(xd, thd, acc)])


def discrete_linearization(dt: float, substeps: int = 4) -> ca.Function:
    """params -> (Ad, Bd, Ed): RK4 over `dt`, linearised about upright at rest."""
    f = pendulum_rhs()
    s, u, d = ca.SX.sym("s", 4), ca.SX.sym("u"), ca.SX.sym("d")
    p = ca.SX.sym("p", 8)
    h, x = dt / substeps, s
    for _ in range(substeps):
        k1 = f(x, u, d, p)
        k2 = f(x + 0.5 * h * k1, u, d, p)
        k3 = f(x + 0.5 * h * k2, u, d, p)
        k4 = f(x + h * k3, u, d, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    jac = [ca.substitute(ca.jacobian(x, v), ca.vertcat(s, u, d), ca.DM.zeros(6))
           for v in (s, u, d)]
    return ca.Function("pendulum_discrete", [p], jac, ["p"], ["Ad", "Bd", "Ed"])


def condensed_qp(dt: float, horizon: int, q: np.ndarray, r: float) -> ca.Function:
    """(params, terminal P) -> (H, F, Phi, Gamma) of the condensed horizon: the stacked states
    Z = Phi z0 + Gamma U, the cost 1/2 U'HU + (F z0)'U (up to a constant)."""
    lin = discrete_linearization(dt)
    p = ca.SX.sym("p", 8)
    P = ca.SX.sym("P", 4, 4)
    Ad, Bd, _ = lin(p)
    n = N_STATE
    rows_phi, blocks = [], [[ca.SX.zeros(n, 1) for _ in range(horizon)] for _ in range(horizon)]
    power = ca.SX.eye(n)
    for _ in range(horizon):
        power = ca.mtimes(Ad, power)
        rows_phi.append(power)
    for k in range(horizon):  # Z_k (after k + 1 moves) = sum_j Ad^(k - j) Bd u_j
        for j in range(k + 1):
            blocks[k][j] = ca.mtimes(rows_phi[k - j - 1], Bd) if k > j else Bd
    Phi = ca.vertcat(*rows_phi)
    Gamma = ca.vertcat(*[ca.horzcat(*row) for row in blocks])
    Qbar = ca.diagcat(*([ca.SX(np.diag(q))] * (horizon - 1) + [P]))
    H = 2 * (ca.mtimes([Gamma.T, Qbar, Gamma]) + r * ca.SX.eye(horizon))
    F = 2 * ca.mtimes([Gamma.T, Qbar, Phi])
    return ca.Function("balance_condensed", [p, P], [H, F, Phi, Gamma], ["p", "P"],
                       ["H", "F", "Phi", "Gamma"])


def param_vector(p: PendulumParams, g: float) -> np.ndarray:
    return np.array([p.body_mass, p.com_height, p.pitch_inertia, p.wheel_mass, p.wheel_inertia,
                     p.wheel_armature, p.wheel_radius, g])


@dataclass
class MpcStats:
    solves: int = 0
    fallbacks: int = 0  # steps the LQR acted because the QP failed or was too slow


class BalanceMPC(BalanceController):
    """`BalanceController` with the sagittal LQR replaced by the constrained MPC above and an
    online pitch-torque offset; yaw, references, traction and relinearisation are the LQR's."""

    def __init__(self, cfg: WbcConfig, wheel_mass: float, wheel_inertia: float,
                 wheel_armature: float, wheel_radius: float):
        self.horizon = cfg.mpc_horizon
        self._ones = np.ones(cfg.mpc_horizon)
        self._condense = condensed_qp(cfg.control_dt, self.horizon, np.array(cfg.lqr_q),
                                      cfg.lqr_r)
        self._lin = discrete_linearization(cfg.control_dt)
        n_var, n_in = self.horizon + 1, 5 * self.horizon + 1
        self.qp = DenseQP(n_var, 0, n_in, cfg.mpc_max_iter, cfg.qp_eps_abs, cfg.mpc_time_limit,
                          warm_start=False)
        self.stats = MpcStats()
        super().__init__(cfg, wheel_mass, wheel_inertia, wheel_armature, wheel_radius)

    def reset(self) -> None:
        super().reset()
        self.qp.reset()

    def relinearize(self, params: PendulumParams) -> None:
        super().relinearize(params)  # LQR gains (the fallback) and yaw
        cfg = self.cfg
        pv = param_vector(params, cfg.gravity)
        Ad, Bd, _ = (np.array(m) for m in self._lin(pv))
        P = solve_dare(Ad, Bd, np.diag(cfg.lqr_q), np.array([[cfg.lqr_r]]))
        H, F, Phi, Gamma = (np.array(m) for m in self._condense(pv, P))
        n = self.horizon
        self._H = np.zeros((n + 1, n + 1))
        self._H[:n, :n] = H
        self._H[n, n] = 2 * cfg.mpc_slack_weight
        self._F, self._Phi, self._Gamma = F, Phi, Gamma
        # rows on the stacked states: wheel speed relative to the body (xdot / r - thetadot)
        # and lean, each bounded both ways through the slack s (row - s <= hi, row + s >= lo)
        r = params.wheel_radius
        speed_row = np.array([0.0, 0.0, 1.0 / r, -1.0])
        lean_row = np.array([0.0, 1.0, 0.0, 0.0])
        S = np.vstack([np.kron(np.eye(n), speed_row), np.kron(np.eye(n), lean_row)])  # [2n, 4n]
        self._S_Phi, self._S_Gamma = S @ Phi, S @ Gamma
        C = np.zeros((5 * n + 1, n + 1))
        C[:n, :n] = np.eye(n)  # torque
        C[n:3 * n, :n], C[n:3 * n, n] = self._S_Gamma, -1.0  # upper: row - s <= hi
        C[3 * n:5 * n, :n], C[3 * n:5 * n, n] = self._S_Gamma, 1.0  # lower: row + s >= lo
        C[5 * n, n] = 1.0  # s >= 0
        self._C = C
        self.qp.reset()

    def sagittal_torque(self, x: np.ndarray, bound: np.ndarray) -> float:
        lean_eq = self.estimator.lean_equilibrium(self.params, self.cfg.gravity)
        return self._solve(x, float(np.sum(bound)), lean_eq)  # a slipped wheel leaves its share

    def _solve(self, x: np.ndarray, tau_max: float, lean_eq: float) -> float:
        cfg, n = self.cfg, self.horizon
        g = np.zeros(n + 1)
        g[:n] = self._F @ x
        g[n] = cfg.mpc_slack_linear
        free = self._S_Phi @ x  # the constrained rows with zero input
        speed_hi = cfg.mpc_wheel_speed_max - self.vx_ref / self.params.wheel_radius
        speed_lo = -cfg.mpc_wheel_speed_max - self.vx_ref / self.params.wheel_radius
        ones = self._ones
        hi = np.concatenate((speed_hi * ones, (cfg.mpc_lean_max - lean_eq) * ones)) - free
        lo = np.concatenate((speed_lo * ones, (-cfg.mpc_lean_max - lean_eq) * ones)) - free
        # the traction bound regrows while the wheels roll (wbc.traction): planning with today's
        # bound throughout made the MPC give up on a catch the LQR, clipped, still made
        full = 2.0 * cfg.wheel_torque_limit
        bound = np.minimum(max(full, tau_max), tau_max + 2.0 * cfg.traction_recovery * cfg.control_dt
                           * np.arange(n))
        inf = 1e20
        free_rows = np.full(2 * n, inf)
        l = np.concatenate((-bound, -free_rows, lo, (0.0,)))
        u = np.concatenate((bound, hi, free_rows, (inf,)))
        res = self.qp.solve(self._H, g, None, None, self._C, l, u)
        self.stats.solves += 1
        if not res.ok:
            self.stats.fallbacks += 1
            return min(max(float(-(self.K @ x)[0]), -tau_max), tau_max)
        return min(max(float(res.z[0]), -tau_max), tau_max)
