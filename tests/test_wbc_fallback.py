"""Faults: every forced case returns a finite, in-limit action and is counted."""

import numpy as np
import pytest

from wlm.wbc.config import WbcConfig
from wlm.wbc.controller import WholeBodyController

TARGET = np.array([0.25, 0.0, 0.15])


def _in_limits(ctl, a):
    rm = ctl.rm
    assert a.shape == (12,)
    assert np.all(np.isfinite(a))
    assert np.all(np.abs(a[:4]) <= rm.leg_effort + 1e-9)
    assert np.all(np.abs(a[4:6]) <= ctl.cfg.wheel_torque_limit + 1e-9)
    assert np.all(a[6:] >= rm.arm_q_lo - 1e-9) and np.all(a[6:] <= rm.arm_q_hi + 1e-9)


@pytest.fixture()
def state():
    ctl = WholeBodyController()
    return ctl, ctl.rm.neutral_stance(), np.zeros(ctl.rm.nv)


def test_nominal_step_is_clean(state):
    ctl, q, v = state
    a = ctl.compute(q, v, 0.0, 0.0, TARGET)
    _in_limits(ctl, a)
    assert ctl.info.mode == "nominal" and ctl.counters.total_faults == 0


@pytest.mark.parametrize("where", ["q", "v", "cmd", "target"])
def test_nan_input_gives_safe_action(state, where):
    ctl, q, v = state
    vx, tgt = 0.0, TARGET.copy()
    if where == "q":
        q = q.copy()
        q[5] = np.nan
    elif where == "v":
        v = v.copy()
        v[[0, 14]] = np.inf
    elif where == "cmd":
        vx = np.nan
    else:
        tgt[1] = np.nan
    a = ctl.compute(q, v, vx, 0.0, tgt)
    _in_limits(ctl, a)
    assert ctl.counters.invalid_input == 1
    assert ctl.info.mode == "safe"


def test_wrong_size_state(state):
    ctl, q, v = state
    a = ctl.compute(q[:10], v, 0.0, 0.0, TARGET)
    _in_limits(ctl, a)
    assert ctl.counters.invalid_input == 1


def test_diverging_balance_state(state):
    ctl, q, v = state
    pitch = 1.0  # far past cfg.lean_max
    q = q.copy()
    q[3:7] = [0.0, np.sin(pitch / 2), 0.0, np.cos(pitch / 2)]
    v = v.copy()
    v[ctl.rm.wheel_v] = 30.0
    a = ctl.compute(q, v, 0.0, 0.0, TARGET)
    _in_limits(ctl, a)
    assert ctl.counters.balance_diverged == 1 and ctl.info.mode == "safe"
    assert np.all(a[4:6] < 0)  # damped wheels oppose their spin


def test_infeasible_qp_falls_back_and_keeps_balancing(state):
    _, q, v = state
    ctl = WholeBodyController(WbcConfig(normal_force_min=1e4))  # > the robot's weight: infeasible
    a = ctl.compute(q, v, 0.0, 0.0, TARGET)
    _in_limits(ctl, a)
    # proxsuite reports this infeasible QP as "max iterations reached": either counter is a fault
    assert ctl.counters.qp_failed + ctl.counters.qp_timeout == 1
    assert ctl.info.mode == "qp_fallback"
    # the wheels still come from the balance LQR (the nominal stance leans forwards)
    assert np.all(a[4:6] > 0)


@pytest.mark.parametrize("kw", [dict(qp_max_iter=1, qp_eps_abs=1e-12), dict(qp_time_limit=0.0)])
def test_solver_timeout_falls_back(state, kw):
    _, q, v = state
    ctl = WholeBodyController(WbcConfig(**kw))
    v = v.copy()
    v[ctl.rm.leg_v] = [1.0, -2.0, 0.5, 1.5]
    a = ctl.compute(q, v, 0.3, 0.2, TARGET)
    _in_limits(ctl, a)
    assert ctl.counters.qp_timeout >= 1 and ctl.info.mode == "qp_fallback"


def test_exception_inside_is_caught(state, monkeypatch):
    ctl, q, v = state

    def boom(*args, **kwargs):
        raise FloatingPointError("forced")

    monkeypatch.setattr(ctl.wbqp, "solve_batch", boom)
    a = ctl.compute(q, v, 0.0, 0.0, TARGET)
    _in_limits(ctl, a)
    assert ctl.counters.qp_failed == 1 and ctl.info.mode == "safe"


def test_huge_commands_stay_in_limits(state):
    ctl, q, v = state
    for _ in range(5):
        a = ctl.compute(q, v, 50.0, -40.0, TARGET)
        _in_limits(ctl, a)
