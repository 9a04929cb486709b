"""The command-to-response lag of the loop, measured from what the controller sends and sees.

A wheel torque sent at control step t changes the wheel's joint speed over the next physics
steps, so without delay the observed speed increment y(t) = qd(t) - qd(t-1) answers the torque
u(t-1). When what the controller sees is `d` steps old (sensing or transport latency, a slow
estimator), the answer shows up at y(t) ~ u(t-1-d). The estimator correlates the step-to-step
changes of y(t) with those of u(t-1-L) for candidate lags L = 0..max_lag, each correlation an
exponential average over `time_constant` seconds, and reads the delay as the lag of the
strongest one. Differences (not the signals themselves) keep the slow drift of a driving robot
out of the correlation; the balance loop's own torque changes are the excitation, so no probing
signal is added.

Measured on the paper's test (both controllers, 0-2 steps of injected latency): the differenced
correlation peaks at the injected lag, e.g. 0.72-0.96 at the true lag against at most 0.51-0.78
at its neighbours (docs/hybrid.md).

Units: lags in control steps; `delay_s` in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wlm.sim.config import CONTROL_DT
from wlm.sim.layout import ACTION_NAMES, OBS_SLICES, TORQUE_JOINTS
from wlm.robot_description import DEFAULT_SPEC

# the wheel torques' columns of the action, in the order of the observed wheel speeds
WHEEL_ACTION_COLUMNS = np.array([ACTION_NAMES.index(j) for j in DEFAULT_SPEC.wheel_joints])
assert all(j in TORQUE_JOINTS for j in DEFAULT_SPEC.wheel_joints)


@dataclass(frozen=True)
class DelayEstimatorConfig:
    max_lag: int = 4  # [control steps] largest delay considered
    time_constant: float = 0.3  # [s] of the exponential averages of the correlations
    # a lag is read only once the correlation at it passes this (a robot at rest, or with its
    # wheels in the air, excites too little to tell)
    min_correlation: float = 0.3
    # ... and its least-squares response is at least this share of the sum of every lag's
    # magnitudes (a single dominant lag; 1/(max_lag + 1) for none)
    min_share: float = 0.5
    # [Nm^2] torque-change power (both wheels, per step) at which a step counts fully: weaker
    # steps update the averages in proportion, so that a robot standing still, whose small
    # torque changes answer its arm's motion more than they drive the wheels, does not wash out
    # what the last lively stretch showed
    full_excitation: float = 0.01
    control_dt: float = CONTROL_DT  # [s]

    def __post_init__(self):
        if not (self.full_excitation > 0 and np.isfinite(self.full_excitation)):
            raise ValueError(f"full_excitation must be a finite number > 0 Nm^2, got "
                             f"{self.full_excitation}")
        if self.max_lag < 1:
            raise ValueError(f"max_lag must be >= 1 control step, got {self.max_lag}")
        if not (self.time_constant > 0 and np.isfinite(self.time_constant)):
            raise ValueError(f"time_constant must be a finite number > 0 s, got {self.time_constant}")
        if not 0 <= self.min_correlation < 1:
            raise ValueError(f"min_correlation must lie in [0, 1), got {self.min_correlation}")
        if not 0 < self.min_share <= 1:
            raise ValueError(f"min_share must lie in (0, 1], got {self.min_share}")

    @property
    def alpha(self) -> float:
        return min(1.0, self.control_dt / self.time_constant)


class ActuationDelayEstimator:
    """Per world, the delay [control steps] between a sent wheel torque and its observed answer.

    Call `update(obs, sent_action)` once per control step with the observation the controller
    acted on and the action that went out; `delay` holds the estimate (-1 until the correlation
    at some lag passes `min_correlation`)."""

    def __init__(self, n_envs: int, cfg: DelayEstimatorConfig = DelayEstimatorConfig()):
        self.cfg = cfg
        self.n_envs = n_envs
        H = cfg.max_lag + 3  # torques kept: u(t-1) .. u(t-2-max_lag)
        self._u = np.zeros((n_envs, H, 2))  # [B, H, wheels], index 0 newest
        self._qd = np.zeros((n_envs, 2))  # last observed wheel speed [rad/s]
        self._dy = np.zeros((n_envs, 2))  # last observed speed increment [rad/s]
        self._seen = np.zeros(n_envs, dtype=int)  # steps since reset
        L = cfg.max_lag + 1
        self.sxy = np.zeros((n_envs, L))
        self.sxx = np.zeros((n_envs, L, L))  # torque changes at every pair of lags
        self.syy = np.zeros(n_envs)

    def reset(self, env_ids: np.ndarray) -> None:
        ids = np.asarray(env_ids, dtype=int)
        for a in (self._u, self._qd, self._dy, self._seen, self.sxy, self.sxx, self.syy):
            a[ids] = 0

    def update(self, obs: np.ndarray, sent_action: np.ndarray) -> np.ndarray:
        """obs [B, OBS_DIM] as the controller saw it at this step, sent_action [B, 12] that went
        out at this step. Returns `delay` [B]."""
        qd = np.asarray(obs[:, OBS_SLICES["wheel_qd"]], float)
        u_now = np.asarray(sent_action[:, WHEEL_ACTION_COLUMNS], float)
        ok = np.isfinite(qd).all(axis=1) & np.isfinite(u_now).all(axis=1)
        qd = np.where(ok[:, None], qd, self._qd)
        u_now = np.where(ok[:, None], u_now, self._u[:, 0])
        y = qd - self._qd  # observed increment at this step
        ddy = y - self._dy  # its change since the last step
        # the torque changes that could have caused it: u(t-1-L) - u(t-2-L), L = 0..max_lag
        du = self._u[:, :-2] - self._u[:, 1:-1]  # [B, max_lag + 1, 2]
        live = self._seen >= self.cfg.max_lag + 3  # every buffer filled since the reset
        power = (du[:, 0] ** 2).sum(-1)  # the newest torque change [Nm^2]
        a = self.cfg.alpha * live * np.minimum(power / self.cfg.full_excitation, 1.0)
        self.sxy += a[:, None] * ((du * ddy[:, None, :]).sum(-1) - self.sxy)
        self.sxx += a[:, None, None] * (np.einsum("blw,bmw->blm", du, du) - self.sxx)
        self.syy += a * ((ddy ** 2).sum(-1) - self.syy)
        self._qd, self._dy = qd, y
        self._u = np.roll(self._u, 1, axis=1)
        self._u[:, 0] = u_now
        self._seen += 1
        return self.delay

    @property
    def correlation(self) -> np.ndarray:
        """[B, max_lag + 1] the averaged correlation at each lag."""
        den = np.sqrt(np.diagonal(self.sxx, axis1=1, axis2=2) * self.syy[:, None])
        return np.divide(self.sxy, den, out=np.zeros_like(self.sxy), where=den > 1e-12)

    @property
    def response(self) -> np.ndarray:
        """[B, max_lag + 1] the least-squares response of the speed increments' changes to the
        torque changes at every lag at once [rad/s per Nm]: unlike the correlations, a smooth
        torque (changes that correlate with their neighbours) does not smear it over the lags."""
        L = self.sxx.shape[1]
        ridge = 1e-6 * np.trace(self.sxx, axis1=1, axis2=2) / L + 1e-12
        A = self.sxx + ridge[:, None, None] * np.eye(L)
        return np.linalg.solve(A, self.sxy[..., None])[..., 0]

    @property
    def delay(self) -> np.ndarray:
        """[B] int: the lag [control steps] of the strongest correlation; -1 while none passes
        `min_correlation` or the runner-up comes within `min_margin` of it."""
        b = self.response
        best = b.argmax(axis=1)
        share = b.max(axis=1) / np.maximum(np.abs(b).sum(axis=1), 1e-12)
        r_best = np.take_along_axis(self.correlation, best[:, None], axis=1)[:, 0]
        clear = (r_best >= self.cfg.min_correlation) & (share >= self.cfg.min_share)
        return np.where(clear, best, -1)

    @property
    def delay_s(self) -> np.ndarray:
        """[B] the delay [s] (nan while unknown)."""
        d = self.delay
        return np.where(d >= 0, d * self.cfg.control_dt, np.nan)
