"""The door scene and task: real contact physics, the latch, a grasp, one episode end to end."""

import json
import math
import re
import warnings

import mujoco
import numpy as np
import pytest

from wlm.robot_description.loaders import load_pinocchio
from wlm.robot_description.mjcf import to_mjcf
from wlm.robot_description.spec import DEFAULT_SPEC
from wlm.robot_description.state_mapping import StateMapping
from wlm.sim.config import ResetConfig, SimConfig
from wlm.sim.mujoco_world import MujocoWorld
from wlm.sim.scenes.door import (HANDLE_JOINT, HANDLE_POS_SENSOR, HANDLE_SITE, HINGE_JOINT,
                                 DoorConfig, DoorRandomization, door_model, lever_pose)
from wlm.tasks.door import DoorCriteria, run_episode


@pytest.fixture(scope="module")
def door():
    return door_model(DoorConfig())


def _push_door(model, handle_torque: float, force: float = 15.0,
               seconds: float = 1.0) -> tuple[float, float]:
    """Hinge and handle angles [rad] after pulling the panel towards the robot with `force` [N]
    (negative: pushing it away) while the lever is turned by `handle_torque` [N m]; the robot
    stands aside, out of reach."""
    d = mujoco.MjData(model)
    d.qpos[0], d.qpos[2] = -3.0, 0.3
    panel, dof = model.body("door").id, model.joint(HANDLE_JOINT).dofadr[0]
    for _ in range(int(seconds / model.opt.timestep)):
        d.xfrc_applied[panel, :3] = (-force, 0.0, 0.0)
        d.qfrc_applied[dof] = handle_torque
        mujoco.mj_step(model, d)
    return (float(d.qpos[model.joint(HINGE_JOINT).qposadr[0]]),
            float(d.qpos[model.joint(HANDLE_JOINT).qposadr[0]]))


def test_object_before_the_robot_is_refused():
    box = ('<body name="box" pos="2 0 0.5"><joint name="box_slide" type="slide" axis="0 0 1"/>'
           '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
           '<geom type="box" size="0.05 0.05 0.05"/></body>')
    xml = to_mjcf(DEFAULT_SPEC).replace("<worldbody>", "<worldbody>" + box, 1)
    with pytest.raises(ValueError, match="first"):
        StateMapping(mujoco.MjModel.from_xml_string(xml), load_pinocchio())


def test_robot_side_of_a_scene_world_is_the_robot_alone(door):
    cfg = SimConfig(n_envs=2, n_threads=1, seed=3)
    with MujocoWorld(cfg) as plain, MujocoWorld(cfg, model=door) as scene:
        np.testing.assert_array_equal(plain.observe(), scene.observe())
        assert scene.state().qpos.shape == plain.state().qpos.shape
        assert scene.object_joints == (HINGE_JOINT, HANDLE_JOINT)
        assert scene.total_mass == pytest.approx(plain.total_mass, abs=1e-12)
        np.testing.assert_array_equal(scene.object_qpos(HINGE_JOINT), [0.0, 0.0])
        hold = np.c_[np.zeros((2, 6)), plain.qpos[:, plain.state_index.arm_q]]
        for _ in range(5):  # the door is 1 m away: the robot moves as in the empty world
            a, b = plain.step(hold), scene.step(hold)
        np.testing.assert_allclose(a, b, atol=1e-8)
        p, _ = lever_pose(DoorConfig(), 0.0, 0.0)
        np.testing.assert_allclose(scene.scene_sensor(HANDLE_POS_SENSOR), [p, p], atol=2e-3)
        snap = scene.state_dict()
        scene.reset()
        scene.load_state_dict(snap)
        np.testing.assert_array_equal(scene.observe(), b)
        with pytest.raises(KeyError, match="door_hinge"):
            plain.object_qpos(HINGE_JOINT)
        with pytest.raises(ValueError, match="robot's qpos"):
            scene.set_state(np.zeros((2, door.nq)), np.zeros((2, door.nv)))


def test_latch_holds_the_door_until_the_lever_turns(door):
    clear = DoorConfig().latch_clear_angle
    for torque in (0.0, 0.1, 0.2):  # [N m] on the lever: short of the clear angle
        hinge, handle = _push_door(door, torque)
        assert handle < clear and hinge < 0.01, (torque, handle, hinge)
    hinge, handle = _push_door(door, 0.8)  # turned past the clear angle: the door swings open
    assert handle > clear and hinge > 0.5


def test_push_door_latch_and_stop():
    push = door_model(DoorConfig(push=True, width=0.8))
    assert _push_door(push, 0.0, force=-15.0)[0] < 0.01  # latched: pushing does nothing
    assert _push_door(push, 0.8, force=-15.0)[0] > 0.5  # unlatched: it swings away
    assert _push_door(push, 0.8, force=15.0)[0] < 0.01  # its stop: it never opens towards us


def test_door_parameters_follow_the_config():
    rng = np.random.default_rng(0)
    a, b = DoorRandomization().sample(rng), DoorRandomization().sample(rng)
    assert a != b and 2.0 <= a.mass <= 5.0 and 0.55 <= a.handle_height <= 0.65
    m = door_model(a)
    assert m.body("door").mass[0] == pytest.approx(a.mass)
    assert m.dof_damping[m.joint(HINGE_JOINT).dofadr[0]] == pytest.approx(a.hinge_damping)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[m.site(HANDLE_SITE).id], lever_pose(a, 0.0, 0.0)[0],
                               atol=1e-9)
    with pytest.raises(ValueError, match="positive"):
        DoorConfig(mass=0.0)
    with pytest.raises(ValueError, match="finite"):
        DoorConfig(distance=math.nan)


def _held_object_world(closed: bool):
    """A balanced robot (WBC, ready pose) with a 0.1 kg block between its open fingers."""
    s = mujoco.MjSpec.from_string(to_mjcf(DEFAULT_SPEC))
    probe = MujocoWorld(SimConfig(n_envs=1, n_threads=1),
                        model=mujoco.MjModel.from_xml_string(to_mjcf(DEFAULT_SPEC)))
    d = probe._scratch
    d.qpos[:] = probe._nominal_qpos
    mujoco.mj_kinematics(probe.model, d)
    site = probe.model.site(DEFAULT_SPEC.gripper_frame).id
    pos, mat = d.site_xpos[site].copy(), d.site_xmat[site].copy()
    probe.close()
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat)
    block = s.worldbody.add_body(name="block", pos=list(pos), quat=list(quat))
    block.add_freejoint(name="block_free")
    g = block.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.015, 0.015],
                       rgba=[0.8, 0.2, 0.2, 1.0])
    g.contype = g.conaffinity = 1
    block.mass, block.inertia, block.explicitinertial = 0.1, [2e-5, 2e-5, 2e-5], True
    reset = ResetConfig(yaw_range=0.0, arm_q_noise=0.0, leg_q_noise=0.0,
                        gripper_opening=0.0 if closed else 1.0)
    return MujocoWorld(SimConfig(n_envs=1, n_threads=1, reset=reset), model=s.compile())


@pytest.mark.parametrize("closed", [True, False])
def test_scripted_grasp_holds_a_block_against_gravity(closed):
    from wlm.wbc.batched import BatchedWbc

    with _held_object_world(closed) as world:
        ctl = BatchedWbc(1)
        ctl.reset(np.arange(1), world.state())
        cmd = world.nominal_commands()[None]
        world.set_commands(cmd)
        z0 = float(world.object_qpos("block_free")[0, 2])
        for _ in range(75):  # 1.5 s
            world.step(ctl.act(world.observe(), world.state(), cmd))
        block = world.object_qpos("block_free")[0, :3]
        grip = world.signals().gripper_pos_world[0]
        # the WBC crouches from the reset stance to its own; the held block goes down with it
        crouch = DEFAULT_SPEC.stance_base_height() - ctl.cfg.base_height
        if closed:
            assert abs(block[2] - (z0 - crouch)) < 0.02 and np.linalg.norm(block - grip) < 0.02
        else:
            assert block[2] < z0 - 0.1  # no grasp: it falls


def test_one_door_episode_end_to_end():
    from wlm.wbc.batched import BatchedWbc

    steps = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the workspace clamp's note
        res = run_episode(BatchedWbc(1), DoorConfig(), seed=0,
                          on_step=lambda w, op: steps.append(op.phase_name))
    assert res.outcome == "success", res
    assert res.peak >= DoorCriteria().open_angle and res.time < DoorCriteria().time_limit
    assert list(res.phases) == ["approach", "reach", "grasp", "turn", "pull"]
    assert len(steps) == round(res.time / 0.02)


def test_one_push_episode_ends_past_the_frame_line():
    from wlm.tasks.door import past_frame_line
    from wlm.wbc.batched import BatchedWbc

    door = DoorConfig(push=True, width=0.8)
    end = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = run_episode(BatchedWbc(1), door, seed=1,
                          on_step=lambda w, op: end.update(base=w.signals().base_pos_world[0]))
    assert res.outcome == "success", res
    assert list(res.phases)[-3:] == ["push", "release", "pass"]
    assert past_frame_line(door, end["base"]) and res.peak >= 0.5


def test_wlm_task_door_json():
    from typer.testing import CliRunner

    from wlm.experiments.cli import app

    r = CliRunner().invoke(app, ["task", "door", "-n", "1", "--seed", "2", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["episodes"] == 1 and set(out["failures"]) == {
        "fell", "constraint_tripped", "dropped", "timed_out"}
    assert out["success_rate"] in (0.0, 1.0) and len(out["rows"]) == 1


def test_wlm_task_options_and_bad_input():
    from typer.testing import CliRunner

    from wlm.experiments.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["task", "--help"], terminal_width=200)
    assert r.exit_code == 0
    for option in ("-n, --episodes", "--seed", "--json", "-c, --controller"):
        assert option in r.output, option
    assert re.search(r"-o, (--\S+, )*--out", r.output)
    r = runner.invoke(app, ["task", "window"])
    assert r.exit_code == 2 and "window" in r.output
    r = runner.invoke(app, ["task", "door", "--seed", "-1"])
    assert r.exit_code == 2


def test_viewer_draws_the_scene_objects(door):
    from wlm.hybrid.viewer import RobotViewer

    class Recorder:  # stands in for meshcat's Visualizer: records the paths it is given
        paths: set = set()

        def __init__(self, path=""):
            self.path = path

        def __getitem__(self, key):
            Recorder.paths.add(f"{self.path}/{key}")
            return Recorder(f"{self.path}/{key}")

        def __getattr__(self, name):
            return lambda *args, **kwargs: None

    viewer = RobotViewer(Recorder(), door)
    assert viewer.objects == ["door", "door_lever", "door_frame", "door_wall"]
    assert {"/scene/door/door_panel", "/scene/door_lever/door_lever_bar"} <= Recorder.paths
    with MujocoWorld(SimConfig(n_envs=1, n_threads=1), model=door) as world:
        viewer.update(world.full_qpos[0], world.commands[0], "wbc")
