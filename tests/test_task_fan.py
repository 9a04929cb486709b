"""The fan scene and task: the knob's contact detent, its kinematics, one episode end to end."""

import json
import math
import warnings

import mujoco
import numpy as np
import pytest

from wlm.sim.scenes.fan import (KNOB_JOINT, KNOB_POS_SENSOR, KNOB_SITE, PLUNGER_JOINT, FanConfig,
                                FanRandomization, fan_model, knob_pose)
from wlm.tasks.fan import FanCriteria, run_episode


@pytest.fixture(scope="module")
def fan():
    return fan_model(FanConfig())


def _turn_knob(model, torque: float, start: float = 0.0,
               seconds: float = 1.0) -> tuple[float, float, float]:
    """(final knob angle [rad], its largest [rad], the plunger's largest lift [m]) with the knob
    started at `start` and turned by a constant `torque` [N m]; the robot stands aside."""
    d = mujoco.MjData(model)
    d.qpos[0], d.qpos[2] = -3.0, 0.3
    knob, plunger = model.joint(KNOB_JOINT), model.joint(PLUNGER_JOINT)
    d.qpos[knob.qposadr[0]] = start
    top, lift = start, 0.0
    for _ in range(int(seconds / model.opt.timestep)):
        d.qfrc_applied[knob.dofadr[0]] = torque
        mujoco.mj_step(model, d)
        top = max(top, float(d.qpos[knob.qposadr[0]]))
        lift = max(lift, float(d.qpos[plunger.qposadr[0]]))
    return float(d.qpos[knob.qposadr[0]]), top, lift


def test_detent_holds_the_knob_until_a_torque_threshold(fan):
    """At a 5 N detent spring the knob breaks away between 0.17 and 0.18 N m (measured)."""
    cfg = FanConfig()
    half = 0.5 * cfg.detent_pitch
    for torque in (0.0, 0.08, 0.15):  # [N m] short of the threshold: it stays in its detent
        end, top, _ = _turn_knob(fan, torque)
        assert top < 0.1 * half and abs(end) < 0.1 * half, (torque, end, top)
    end, top, lift = _turn_knob(fan, 0.2)  # past it: the knob clicks through every detent
    assert top > cfg.detent_pitch and lift > 0.8 * (cfg.crest_radius - cfg.seat_radius)
    assert _turn_knob(fan, -0.2)[0] < 0.0  # and its stop keeps it near off the other way


def test_a_released_knob_snaps_into_the_nearer_detent(fan):
    pitch = FanConfig().detent_pitch
    assert _turn_knob(fan, 0.0, start=0.6 * pitch)[0] == pytest.approx(pitch, abs=0.03)
    assert _turn_knob(fan, 0.0, start=0.4 * pitch)[0] == pytest.approx(0.0, abs=0.03)


def test_a_stiffer_spring_holds_harder():
    soft = fan_model(FanConfig(detent_force=3.5))
    stiff = fan_model(FanConfig(detent_force=6.5))
    assert _turn_knob(soft, 0.15)[1] > FanConfig().detent_pitch  # 0.12 N m breaks it away
    assert _turn_knob(stiff, 0.15)[1] < 0.05  # 0.23 N m is needed


def test_fan_parameters_follow_the_config():
    rng = np.random.default_rng(0)
    a, b = FanRandomization().sample(rng), FanRandomization().sample(rng)
    assert a != b and 0.5 <= a.knob_height <= 0.65 and 3.5 <= a.detent_force <= 6.5
    m = fan_model(a)
    d = mujoco.MjData(m)
    d.qpos[m.joint(KNOB_JOINT).qposadr[0]] = 0.3
    mujoco.mj_forward(m, d)
    p, R = knob_pose(a, 0.3)
    np.testing.assert_allclose(d.site_xpos[m.site(KNOB_SITE).id], p, atol=1e-9)
    np.testing.assert_allclose(d.site_xmat[m.site(KNOB_SITE).id].reshape(3, 3), R, atol=1e-9)
    np.testing.assert_allclose(d.sensor(KNOB_POS_SENSOR).data, p, atol=1e-9)
    # the knob's axis points into the console, pitched down by the tilt
    np.testing.assert_allclose(FanConfig(yaw=0.0).knob_rotation()[:, 2],
                               [math.cos(0.5), 0.0, -math.sin(0.5)], atol=1e-12)
    with pytest.raises(ValueError, match="positive"):
        FanConfig(knob_mass=0.0)
    with pytest.raises(ValueError, match="finite"):
        FanConfig(distance=math.inf)
    with pytest.raises(ValueError, match="between two teeth"):
        FanConfig(teeth=4, tooth_radius=0.002, ball_radius=0.002)
    with pytest.raises(ValueError, match="lower bound"):
        FanRandomization(knob_height=(0.7, 0.5)).sample(rng)


def test_one_fan_episode_end_to_end():
    from wlm.wbc.batched import BatchedWbc

    knob = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the workspace clamp's note
        res = run_episode(BatchedWbc(1), FanConfig(), seed=0,
                          on_step=lambda w, op: knob.append(float(w.object_qpos(KNOB_JOINT)[0])))
    assert res.outcome == "success", res
    assert list(res.phases) == ["approach", "reach", "grasp", "twist"]
    assert res.time < FanCriteria().time_limit
    assert knob[-1] >= FanCriteria().success_angle(FanConfig()) and res.peak == max(knob)
    assert max(knob[:int(res.phases["twist"] / 0.02)]) < 0.05  # nothing turned it before


def test_wlm_task_fan_json():
    from typer.testing import CliRunner

    from wlm.experiments.cli import app

    r = CliRunner().invoke(app, ["task", "fan", "-n", "1", "--seed", "3", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["task"] == "fan" and out["criteria"]["time_limit_s"] == 10.0
    assert out["rows"][0]["outcome"] in ("success", "fell", "constraint_tripped", "dropped",
                                         "timed_out")
    assert {"max_knob", "scene"} <= set(out["rows"][0])
