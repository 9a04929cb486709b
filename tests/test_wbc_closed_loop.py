"""Closed loop in MuJoCo (single MjData, 50 Hz control, 4 physics steps per action)."""

import pytest

from wlm.wbc.controller import WholeBodyController
from wbc_mujoco_loop import MujocoLoop, run_episode


@pytest.fixture(scope="module")
def loop():
    sim = MujocoLoop()
    return sim, WholeBodyController(model=sim.rm)


def test_stand_and_reach_without_falling(loop):
    sim, ctl = loop
    r = run_episode(ctl, sim, 0.0, 0.0, steps=250, seed=1)  # 5 s, target random-walking in the box
    assert not r["fallen"]
    assert r["gripper_err_median"] < 0.03
    assert r["torque_violations"] == 0
    assert r["counters"]["qp_failed"] == 0 and r["counters"]["balance_diverged"] == 0
    assert r["vx_rmse_settled"] < 0.1


def test_drive_forwards_at_half_a_metre_per_second(loop):
    sim, ctl = loop
    r = run_episode(ctl, sim, 0.5, 0.0, steps=200, seed=2)
    assert not r["fallen"]
    assert r["vx_rmse_settled"] < 0.1
    assert r["torque_violations"] == 0


def test_drive_and_turn(loop):
    sim, ctl = loop
    r = run_episode(ctl, sim, 0.5, 0.5, steps=200, seed=3)
    assert not r["fallen"]
    assert r["wz_rmse_settled"] < 0.15 and r["vx_rmse_settled"] < 0.1


def test_controller_times_every_step(loop):
    # timing targets are measured by `wlm eval`, never asserted here (noisy machines)
    sim, ctl = loop
    run_episode(ctl, sim, 0.5, 0.5, steps=100, seed=4)
    assert len(ctl.compute_times) >= 100
    assert 0 < ctl.timing_summary()["median_ms"] < float("inf")
