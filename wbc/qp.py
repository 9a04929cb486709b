"""A kept, warm-started, iteration-bounded proxsuite dense QP with a status check.

    minimise 1/2 z^T H z + g^T z   s.t.   A z = b,   l <= C z <= u

The solver object is built once for fixed sizes and then only updated, warm-starting from the
previous solution (docs/design.md: rebuilding costs ~4x, and proxsuite's default 10000
iterations can take minutes on a falling state, so the bound is set here and checked).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from proxsuite import proxqp


@dataclass
class QpResult:
    ok: bool  # solved to tolerance, finite, within the time limit
    z: np.ndarray
    status: str  # "solved", "max_iter", "infeasible", "nonfinite", "timeout", "error"
    iterations: int
    solve_time: float  # [s] wall clock of update + solve


_STATUS = {
    proxqp.QPSolverOutput.PROXQP_SOLVED: "solved",
    proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: "max_iter",
    proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: "infeasible",
    proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: "infeasible",
    proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "infeasible",
}


class DenseQP:
    def __init__(self, n: int, n_eq: int, n_in: int, max_iter: int, eps_abs: float,
                 time_limit: float | None, warm_start: bool = True):
        # warm_start: start from the previous primal and dual solution. proxsuite's stopping
        # test reads residuals only, so where bounds move between solves a warm start can be
        # declared optimal at once with the old (now wrong) active set: cold there.
        self.warm_start = warm_start
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        self.max_iter, self.eps_abs, self.time_limit = max_iter, eps_abs, time_limit
        self._qp = None
        self.last = QpResult(False, np.zeros(n), "not_run", 0, 0.0)

    def _build(self) -> None:
        qp = proxqp.dense.QP(self.n, self.n_eq, self.n_in)
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = min(self.max_iter, 200)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.verbose = False
        qp.settings.initial_guess = (proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
                                     if self.warm_start else proxqp.InitialGuess.NO_INITIAL_GUESS)
        self._qp = qp
        self._initialised = False

    def reset(self) -> None:
        """Forget the warm start (e.g. after a fault)."""
        self._qp = None

    def solve(self, H, g, A=None, b=None, C=None, l=None, u=None) -> QpResult:
        t0 = time.perf_counter()
        if self._qp is None:
            self._build()
        qp = self._qp
        try:
            if not self._initialised:
                qp.init(H, g, A, b, C, l, u)
                self._initialised = True
            else:
                qp.update(H, g, A, b, C, l, u)
            qp.solve()
        except (RuntimeError, ValueError) as exc:  # bad sizes / non-finite data
            self.reset()
            self.last = QpResult(False, np.zeros(self.n), f"error: {exc}", 0,
                                 time.perf_counter() - t0)
            return self.last
        dt = time.perf_counter() - t0
        results = qp.results
        info = results.info
        status = _STATUS.get(info.status) or str(info.status)
        z = np.array(results.x)
        it = int(info.iter)
        if status == "solved" and not np.isfinite(z).all():
            status = "nonfinite"
        if status == "solved" and self.time_limit is not None and dt > self.time_limit:
            status = "timeout"
        ok = status == "solved"
        if not ok:
            self.reset()  # a bad warm start would poison the next solve
        self.last = QpResult(ok, z, status, it, dt)
        return self.last
