"""The baton scene, the gripper camera and its detector, the tracker, one episode end to end."""

import json
import math
import warnings

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wlm.sim.camera import CAMERA_NAME, CameraConfig, GripperCamera
from wlm.sim.config import ResetConfig, SimConfig
from wlm.sim.layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC
from wlm.sim.mujoco_world import MujocoWorld
from wlm.sim.scenes.baton import (BATON_POS_SENSOR, SWAY_JOINT, TOUCH_SENSORS, TRACK_JOINT,
                                  BatonConfig, BatonRandomization, baton_model)
from wlm.tasks.baton import BatonCriteria, BatonTracker, run_episode
from wlm.tasks.baton_detector import detect
from wlm.tasks.operator import pitched_grasp, slew, turn_towards

STILL = dict(speed=0.0, sway=0.0)


def test_camera_rides_the_wrist_and_the_fingers_feel():
    m = baton_model()
    assert m.camera(CAMERA_NAME).bodyid[0] == m.body("arm_link6").id
    assert all(m.sensor(name).type[0] == mujoco.mjtSensor.mjSENS_TOUCH for name in TOUCH_SENSORS)


def test_the_runner_walks_at_its_pace_and_sways():
    cfg = BatonConfig(speed=0.15, sway=0.05, sway_period=4.0, heading=0.2)
    m = baton_model(cfg)
    d = mujoco.MjData(m)
    d.qpos[0], d.qpos[2] = -3.0, 0.3  # the robot aside, out of reach
    mujoco.mj_forward(m, d)
    ys, sensor = [], m.sensor(BATON_POS_SENSOR).adr[0]
    start = d.sensordata[sensor:sensor + 3].copy()
    for _ in range(int(4.0 / m.opt.timestep)):  # one sway period
        mujoco.mj_step(m, d)
        ys.append(d.qpos[m.joint(SWAY_JOINT).qposadr[0]])
    assert d.qvel[m.joint(TRACK_JOINT).dofadr[0]] == pytest.approx(0.15, abs=0.002)
    moved = d.sensordata[sensor:sensor + 3] - start
    assert math.atan2(moved[1], moved[0]) == pytest.approx(0.2, abs=0.03)  # along its track
    assert max(ys) == pytest.approx(0.05, abs=0.002) and min(ys) == pytest.approx(-0.05, abs=0.002)
    assert ys[-1] == pytest.approx(0.05, abs=0.005)  # back after one period
    # a pull against its pace slows it: the runner's damping, not a script
    d.xfrc_applied[m.body("baton_hand").id, :3] = (-20.0, 0.0, 0.0)
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert d.qvel[m.joint(TRACK_JOINT).dofadr[0]] < 0.15 - 0.05


def _look_world(cfg: BatonConfig, pitch: float = 0.3) -> MujocoWorld:
    """A balanced robot (WBC) with its gripper in the chase's look pose."""
    from wlm.wbc.batched import BatchedWbc

    world = MujocoWorld(SimConfig(n_envs=1, n_threads=1, reset=ResetConfig(yaw_range=0.0)),
                        model=baton_model(cfg))
    world.reset()
    ctl = BatchedWbc(1)
    ctl.reset(np.arange(1), world.state())
    cmd = world.nominal_commands().copy()
    rot = Rotation.from_matrix(world.signals().gripper_rot_world[0])
    goal = Rotation.from_matrix(pitched_grasp(0.0, pitch))
    target = world.signals().gripper_pos_arm[0].copy()
    for _ in range(75):
        rot, target = turn_towards(rot, goal, 0.02), slew(target, np.array([0.25, 0, 0.2]), 0.005)
        cmd[CMD_GRIPPER_POS], cmd[CMD_GRIPPER_ROTVEC] = target, rot.as_rotvec()
        world.set_commands(cmd[None])
        world.step(ctl.act(world.observe(), world.state(), cmd[None]))
    return world


@pytest.mark.parametrize("distance, lateral", [(0.7, 0.0), (1.3, 0.12)])
def test_detector_finds_the_whole_baton_within_a_centimetre(distance, lateral):
    cfg = BatonConfig(distance=distance, lateral=lateral, height=0.5, **STILL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        world = _look_world(cfg)
    with world:
        camera = GripperCamera(world.model)
        try:
            image = camera.render(world.full_qpos[0])
            det = detect(image, camera, *camera.pose(), cfg.radius, cfg.length)
        finally:
            camera.close()
        assert image.shape == (CameraConfig().height, CameraConfig().width, 3)
        # the renderer was built with the camera's quality, not the model's (costlier) defaults
        assert world.model.vis.quality.shadowsize == CameraConfig().shadow_map_px
        assert world.model.vis.quality.offsamples == CameraConfig().multisamples
        truth = world.scene_sensor(BATON_POS_SENSOR)[0]
        assert det is not None and det.by_length
        assert np.linalg.norm(det.position - truth) < 0.01, (det, truth)


def test_detector_ranges_a_cut_off_baton_by_its_diameter_and_sees_nothing_without_it():
    cfg = BatonConfig(distance=0.45, height=0.5, **STILL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        world = _look_world(cfg, pitch=0.5)
    with world:
        camera = GripperCamera(world.model)
        try:
            image = camera.render(world.full_qpos[0])
            det = detect(image, camera, *camera.pose(), cfg.radius, cfg.length)
            truth = world.scene_sensor(BATON_POS_SENSOR)[0]
            assert det is not None and not det.by_length  # it runs off the image
            assert np.linalg.norm((det.position - truth)[:2]) < 0.01, (det, truth)
            image[...] = 128  # nothing red: no detection
            assert detect(image, camera, *camera.pose(), cfg.radius, cfg.length) is None
        finally:
            camera.close()


def test_tracker_learns_the_pace_and_gates_an_outlier():
    tr = BatonTracker()
    v = np.array([0.15, -0.05, 0.0])
    for k in range(40):
        t = 0.1 * k
        assert tr.update(t, np.array([1.0, 0.0, 0.5]) + v * t)
    np.testing.assert_allclose(tr.v, v, atol=0.01)
    np.testing.assert_allclose(tr.predict(4.5), np.array([1.0, 0.0, 0.5]) + v * 4.5, atol=0.01)
    assert not tr.update(4.0, np.array([3.0, 0.0, 0.5]))  # 2 m off the prediction
    assert tr.update(4.0, tr.predict(4.0) + [0.0, 0.0, 0.3], whole=False)  # height not used
    assert tr.p[2] == pytest.approx(0.5, abs=1e-6)


def test_baton_parameters_follow_the_config():
    rng = np.random.default_rng(0)
    a = BatonRandomization().sample(rng)
    assert 0.45 <= a.height <= 0.6 and 0.08 <= a.speed <= 0.2
    m = baton_model(a)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.sensor(BATON_POS_SENSOR).data,
                               a.track_start() + [-math.sin(a.heading) * a.sway,
                                                  math.cos(a.heading) * a.sway, 0.0], atol=1e-9)
    with pytest.raises(ValueError, match="positive"):
        BatonConfig(radius=0.0)
    with pytest.raises(ValueError, match="floor"):
        BatonConfig(height=0.1)
    with pytest.raises(ValueError, match="rate"):
        CameraConfig(rate=0.0)
    with pytest.raises(ValueError, match="shadow_map_px"):
        CameraConfig(shadow_map_px=0)
    with pytest.raises(ValueError, match="multisamples"):
        CameraConfig(multisamples=-1)


def test_one_baton_episode_end_to_end():
    from wlm.wbc.batched import BatchedWbc

    figures = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the workspace clamp's note
        res = run_episode(BatchedWbc(1), BatonConfig(), seed=0, figures=figures)
    assert res.outcome == "success", res
    assert list(res.phases) == ["chase", "reach", "grasp", "hold"]
    assert res.time < BatonCriteria().time_limit
    assert res.peak == pytest.approx(BatonCriteria().hold_time, abs=0.021)  # one step
    f = figures[0]
    assert f.frames == pytest.approx(res.time * CameraConfig().rate, abs=1)
    assert len(f.whole_errors) >= 10 and np.median(f.whole_errors) < 0.015


def test_wlm_task_baton_json():
    from typer.testing import CliRunner

    from wlm.experiments.cli import app

    r = CliRunner().invoke(app, ["task", "baton", "-n", "1", "--seed", "1", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["task"] == "baton" and out["criteria"]["time_limit_s"] == 15.0
    cam = out["camera"]
    assert cam["rate_hz"] == 10.0 and cam["frames"] > 0 and cam["render_fps_wall"] > 0
    assert "longest_hold" in out["rows"][0]


def test_a_track_lost_while_reaching_sends_the_operator_back_to_the_chase():
    from wlm.tasks.baton import BatonOperator, BatonReading

    with MujocoWorld(SimConfig(n_envs=1, seed=0), model=baton_model(BatonConfig(**STILL))) as world:
        world.reset()
        op = BatonOperator(world)
        sig = world.signals()

        def reading(t, detections=()):
            return BatonReading(t=t, base_pos=sig.base_pos_world[0].copy(), base_yaw=0.0,
                                forward_speed=0.0, gripper_pos_arm=sig.gripper_pos_arm[0].copy(),
                                gripper_rot=sig.gripper_rot_world[0].copy(),
                                gripper_pos_world=sig.gripper_pos_world[0].copy(),
                                detections=list(detections))

        op(reading(0.0))  # the chase begins
        op.phase = op.phases["reach"]  # reaching for a baton seen until t = 2 s
        op.phase.begin(reading(2.0))
        for k in range(4):
            op.tracker.update(1.7 + 0.1 * k, np.array([1.0, 0.0, 0.5]))
        assert op(reading(2.02)).vector is not None and op.phase_name == "reach"
        op(reading(2.6))  # no detection for 0.6 s: the track is dropped
        cmd = op(reading(2.62))
        assert op.phase_name == "chase"
        assert np.all(np.isfinite(cmd.vector))
