"""Teleop without a browser: message validation, clamping, script parsing, the watchdog's safe
stop, mode switching and the session loop surviving bad input."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from wlm.hybrid.commands import CommandLimits, MessageError, TeleopCommand, parse_message
from wlm.hybrid.script import ScriptError, ScriptPlayer, load_script

LIM = CommandLimits()
SCRIPTS = Path(__file__).resolve().parents[1] / "hybrid" / "scripts"


# ---- messages ------------------------------------------------------------------------------------
@pytest.mark.parametrize("raw, why", [
    ("{not json", "malformed JSON"),
    ("[1, 2]", "JSON object"),
    ('"command"', "JSON object"),
    ('{"vx": 1}', "unknown message type"),
    ('{"type": "fly"}', "unknown message type"),
    ('{"type": "command", "speed": 1}', "unknown command keys"),
    ('{"type": "command", "vx": "fast"}', "must be a number"),
    ('{"type": "command", "vx": true}', "must be a number"),
    ('{"type": "command", "vx": NaN}', "finite"),
    ('{"type": "command", "vx": 1e308, "wz": Infinity}', "out of range|finite"),
    ('{"type": "command", "vx": 3.5}', "out of range"),
    ('{"type": "command", "wz": -0.9}', "out of range"),
    ('{"type": "command", "target": [0.25, 0.0]}', "3 numbers"),
    ('{"type": "command", "target": [0.25, 0.0, 0.9]}', r"target\[2\]"),
    ('{"type": "command", "gripper": 2}', "out of range"),
    ('{"type": "mode", "mode": "autopilot"}', "unknown mode"),
    ('{"type": "mode", "mode": "wbc", "x": 1}', "nothing else"),
    ('{"type": "reset", "now": true}', "no other keys"),
    (b'{"type": "reset"}', "binary"),
    ('{"type": "command", "vx": ' + "1" * 5000 + "}", "longer than"),
])
def test_rejected_messages(raw, why):
    with pytest.raises(MessageError, match=why):
        parse_message(raw, LIM)


def test_commands_clamped_to_trained_ranges():
    msg = parse_message(json.dumps({"type": "command", "vx": 2.4, "wz": -0.55,
                                    "target": [0.40, -0.12, 0.0], "grip_yaw": 0.3}), LIM)
    assert msg.fields == {"vx": 2.0, "wz": -0.5, "target": (0.375, -0.1, 0.0), "grip_yaw": 0.3}
    assert parse_message('{"type": "heartbeat"}', LIM).type == "heartbeat"
    assert parse_message('{"type": "mode", "mode": "hybrid"}', LIM).fields == {"mode": "hybrid"}


def test_command_vector_rotates_the_nominal_grasp_about_z():
    from scipy.spatial.transform import Rotation

    nominal = np.array([0.0, 2.5, 0.0])
    v = TeleopCommand(vx=0.5, grip_yaw=0.0).vector(nominal)
    np.testing.assert_allclose(v[:5], [0.5, 0.0, 0.25, 0.0, 0.15])
    np.testing.assert_allclose(v[5:], nominal, atol=1e-12)
    v = TeleopCommand(grip_yaw=math.pi / 2).vector(nominal)
    R = Rotation.from_rotvec(v[5:]).as_matrix()
    R0 = Rotation.from_rotvec(nominal).as_matrix()
    np.testing.assert_allclose(R, Rotation.from_euler("z", math.pi / 2).as_matrix() @ R0, atol=1e-12)


def test_pitch_and_roll_turn_the_hand_in_its_own_frame_within_the_trained_ranges():
    from scipy.spatial.transform import Rotation

    nominal = np.array([0.0, 2.5, 0.0])
    v = TeleopCommand(grip_pitch=-0.5, grip_roll=1.2).vector(nominal)
    own = (Rotation.from_rotvec(nominal).inv() * Rotation.from_rotvec(v[5:])).as_euler("xyz")
    np.testing.assert_allclose(own, [0.0, -0.5, 1.2], atol=1e-12)  # as OrientationDraws draws
    msg = parse_message(json.dumps({"type": "command", "grip_pitch": 0.5, "grip_roll": -1.9}),
                        LIM)
    assert msg.fields == {"grip_pitch": LIM.grip_pitch[1], "grip_roll": LIM.grip_roll[0]}
    with pytest.raises(MessageError, match="grip_pitch"):
        parse_message('{"type": "command", "grip_pitch": 3.0}', LIM)


# ---- scripts ---------------------------------------------------------------------------------------
def test_shipped_script_parses():
    events = load_script(SCRIPTS / "door_approach.jsonl")
    assert events[0].t == 0.0 and events[0].mode == "hybrid"
    assert max(e.fields.get("vx", 0.0) for e in events) == 0.8
    player = ScriptPlayer(events)
    assert [e.t for e in player.due(1.0)] == [0.0, 1.0]
    assert player.due(1.5) == []
    assert not player.done


def test_csv_script(tmp_path):
    p = tmp_path / "chase.csv"
    p.write_text("# target chase\nt,vx,wz,x,y,z,gripper,mode\n0,0.5,,0.3,0.05,0.2,1,wbc\n"
                 "1.5,,0.2,,,,0,\n3,0,0,0.2,-0.05,0.1,,\n")
    ev = load_script(p)
    assert [e.t for e in ev] == [0.0, 1.5, 3.0]
    assert ev[0].fields == {"vx": 0.5, "target": (0.3, 0.05, 0.2), "gripper": 1.0}
    assert ev[0].mode == "wbc"
    assert ev[1].fields == {"wz": 0.2, "gripper": 0.0}


@pytest.mark.parametrize("name, text, why", [
    ("a.jsonl", '{"vx": 0.5}\n', "needs a time"),
    ("a.jsonl", '{"t": 0}\n{"t": 1, "vx": 9}\n', r"a.jsonl:2: vx=9 is out of range"),
    ("a.jsonl", '{"t": 1}\n{"t": 0.5}\n', "time order"),
    ("a.jsonl", '{"t": 0, "mode": "jet"}\n', "unknown mode"),
    ("a.jsonl", '{"t": 0, "colour": 1}\n', "unknown command keys"),
    ("a.jsonl", "{oops\n", "malformed JSON"),
    ("a.jsonl", "# nothing\n", "no events"),
    ("a.csv", "t,speed\n0,1\n", "unknown columns"),
    ("a.csv", "t,x,y\n0,0.3,0.0\n", "x, y and z together"),
    ("a.csv", "t,vx\n0,fast\n", "could not convert"),
])
def test_bad_scripts(tmp_path, name, text, why):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(ScriptError, match=why):
        load_script(p)


# ---- the session (no server) -----------------------------------------------------------------------
class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


@pytest.fixture(scope="module")
def session():
    from wlm.hybrid.teleop import TeleopConfig, TeleopSession

    clock = FakeClock()
    s = TeleopSession(TeleopConfig(mode="wbc", input_timeout=1.0, stop_decel=1.5), clock=clock,
                      echo=lambda text: None)
    s.fake_clock = clock
    return s


def test_session_applies_commands_and_survives_bad_messages(session):
    s, clock = session, session.fake_clock
    s.reset()
    clock.now = 10.0
    assert s.handle('{"type": "command", "vx": 0.6}') is None
    for raw in ("{not json", '{"type": "command", "vx": 40}', '{"type": "command", "x": 1}'):
        reply = s.handle(raw)
        assert reply["type"] == "error" and reply["error"]
    assert s.rejected == 3 and len(s.errors) == 3
    for _ in range(25):
        clock.now += 0.02
        s.handle('{"type": "heartbeat"}')
        s.step()
    assert s.applied_commands[0] == pytest.approx(0.6)
    assert s.world.commands[0, 0] == pytest.approx(0.6)  # what the simulation receives
    assert s.snapshot()["command"]["vx"] == pytest.approx(0.6)
    assert not s.fallen and s.steps >= 25


def test_session_safe_stop_when_input_stops(session):
    s, clock = session, session.fake_clock
    s.reset()
    clock.now = 100.0
    s.handle('{"type": "command", "vx": 0.9, "wz": 0.3, "target": [0.35, 0.08, 0.3]}')
    s.step()
    assert s.stopped_reason == ""
    clock.now += 1.5  # the page went quiet
    for _ in range(40):
        s.step()
    assert "safe stop" in s.stopped_reason
    c = s.command
    assert c.vx == 0.0 and c.wz == 0.0
    assert c.target == s.nominal.target and c.grip_yaw == 0.0
    snap = s.snapshot()
    assert snap["safe_stop"] and snap["command"]["vx"] == 0.0
    # input resumes: the stop clears
    s.handle('{"type": "heartbeat"}')
    s.step()
    assert s.stopped_reason == ""


def test_session_mode_switch_and_reset(session):
    s, clock = session, session.fake_clock
    clock.now = 200.0
    assert s.handle('{"type": "mode", "mode": "hybrid"}') is None
    assert s.mode == "hybrid"
    s.step()
    snap = s.snapshot()
    assert set(snap["monitors"]) >= {"joint_limit", "centroid", "contact_force", "action_sanity"}
    assert "switches" in snap
    assert s.handle('{"type": "reset"}') is None
    assert s.command.vx == 0.0
    s.handle('{"type": "mode", "mode": "wbc"}')
    assert s.mode == "wbc"


def test_session_replays_a_script():
    from wlm.hybrid.teleop import TeleopConfig, TeleopSession

    events = load_script(SCRIPTS / "door_approach.jsonl")
    s = TeleopSession(TeleopConfig(mode="wbc", seconds=2.5), script=events,
                      echo=lambda text: None)
    seen = []
    while not s.finished:
        s.step()
        seen.append(s.applied_commands[0])
    assert s.mode == "hybrid"  # the script's first event
    assert seen[10] == 0.0 and seen[60] == pytest.approx(0.4) and seen[-1] == pytest.approx(0.8)
    assert s.stopped_reason == ""  # a running script is the input: no safe stop
    assert s.world.state().qpos[0, 0] > 0.2  # it drove forwards


def test_limits_follow_the_controller_in_charge():
    from wlm.hybrid.teleop import TeleopConfig, TeleopSession
    from wlm.wbc.config import WbcConfig

    vx_max = WbcConfig().vx_max
    s = TeleopSession(TeleopConfig(mode="wbc"), clock=lambda: 0.0, echo=lambda _: None)
    assert s.limits.vx == pytest.approx((-vx_max, vx_max))  # the WBC's speed saturation
    assert s.handle(json.dumps({"type": "command", "vx": 1.15})) is None
    assert s.command.vx == pytest.approx(1.15)
    s.set_mode("policy")  # trained on [-1, 1] m/s: the command is cut back
    assert s.policy_real and s.limits.vx == (-1.0, 1.0) and s.command.vx == 1.0
    assert s.handle(json.dumps({"type": "command", "vx": 1.3})) is None  # a little over: clamped
    assert s.command.vx == 1.0
    assert s.handle(json.dumps({"type": "command", "vx": 1.8}))["type"] == "error"
    s.set_mode("hybrid")
    assert s.limits.vx == (-1.0, 1.0)
    st = s.snapshot()
    assert st["limits"]["vx"] == [-1.0, 1.0] and set(st["measured"]) == {"vx", "wz"}
    assert CommandLimits().narrowed(vx=(-5.0, 0.5)).vx == (-2.0, 0.5)
    # who is in charge in the hybrid: the policy, the WBC holding the arm only, or the WBC
    from wlm.hybrid.supervisor import FALLBACK

    sup = s.controller()
    assert s.in_charge() == "policy"
    sup.active[0], sup.arm_only[0] = FALLBACK, True
    assert s.in_charge() == s.in_charge_color_key() == "wbc_arm"
    sup.arm_only[0] = False
    assert s.in_charge() == "wbc"


def test_session_in_a_task_scene_drives_among_its_objects():
    """`wlm teleop --scene door`: the session's world is the task's scene, and the viewer gets
    the whole scene's configuration (the door's joints too), not only the robot's."""
    from wlm.experiments.task import TASKS
    from wlm.hybrid.teleop import TeleopConfig, TeleopSession

    class Viewer:
        qpos = None

        def update(self, qpos, *rest):
            self.qpos = qpos

    viewer = Viewer()
    model = TASKS["door"].scene_model(seed=0)
    s = TeleopSession(TeleopConfig(mode="wbc"), viewer_factory=lambda world: viewer,
                      echo=lambda text: None, model=model, clock=lambda: 0.0)
    assert {"door_hinge", "door_handle"} <= set(s.world.object_joints)
    s.handle('{"type": "command", "vx": 0.4}')
    for _ in range(50):
        s.handle('{"type": "heartbeat"}')
        s.step()
    assert len(viewer.qpos) == model.nq > s.world.state().qpos.shape[1]
    assert s.world.state().qpos[0, 0] > 0.1 and not s.fallen


def test_teleop_unknown_scene_is_a_usage_error():
    from typer.testing import CliRunner

    from wlm.experiments.cli import app

    r = CliRunner().invoke(app, ["teleop", "--scene", "kitchen", "--port", "0"])
    assert r.exit_code == 2 and "unknown scene 'kitchen'" in r.output
