"""The teleop page in a task scene shows what `wlm task` measures (tasks.watch): the state
JSON the page reads carries the task's angles, holds, time left and the outcome by the task's
criteria; a recorded episode stores that outcome."""

import dataclasses
import http.client
import json

import pytest

from wlm.experiments.task import TASKS, teleop_recorder, teleop_scene
from wlm.hybrid.teleop import TeleopConfig, TeleopServer, TeleopSession
from wlm.learning.recording import read_recording
from wlm.tasks.watch import task_watch
from support import serving


@pytest.fixture(scope="module")
def served_door():
    model, watch = teleop_scene("door", 0)
    session = TeleopSession(TeleopConfig(mode="wbc"), echo=lambda _: None, model=model,
                            watch=watch, clock=lambda: 0.0)
    with serving(TeleopServer(session)) as server:
        yield session, server


def _state(server) -> dict:
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    conn.request("GET", "/state.json", headers={"Host": f"127.0.0.1:{server.port}"})
    body = conn.getresponse().read()
    conn.close()
    return json.loads(body)


def test_the_state_json_in_the_door_scene_carries_the_task_readout(served_door):
    session, server = served_door
    from support import wait_until

    wait_until(lambda: _state(server)["step"] > 10, 10, "a few steps")
    task = _state(server)["task"]
    door = TASKS["door"].scene_config(0)
    assert task["task"] == "door" and task["outcome"] is None
    assert abs(task["hinge_rad"]) < 0.02 and task["open_angle_rad"] == 0.5
    assert task["latch_clear_angle_rad"] == pytest.approx(door.latch_clear_angle, abs=1e-4)
    assert task["lever_past_latch"] is False and task["latch_cleared"] is False
    assert 19.0 < task["time_left_s"] < 20.0 and task["holding"] is False
    # flat ground: no task in the readout
    flat = TeleopSession(TeleopConfig(mode="wbc"), echo=lambda _: None, clock=lambda: 0.0)
    assert flat.snapshot()["task"] is None


def _set_object(world, joint: str, value: float) -> None:
    """Put a scene joint at `value` [rad] (its qpos entry in the world's physics state)."""
    sd = world.state_dict()
    sd["state"][0, 1 + int(world.model.joint(joint).qposadr[0])] = value
    world.load_state_dict(sd)


def test_an_opened_door_is_a_success_on_the_page_and_in_the_recording(tmp_path):
    model, watch = teleop_scene("door", 0)
    rec = teleop_recorder(tmp_path / "rec", "door", 0, "wbc")
    s = TeleopSession(TeleopConfig(mode="wbc"), echo=lambda _: None, model=model, watch=watch,
                      recorder=rec, clock=lambda: 0.0)
    s.handle('{"type": "heartbeat"}')
    for _ in range(5):
        s.step()
    assert s.snapshot()["task"]["outcome"] is None
    _set_object(s.world, "door_handle", 0.6)  # a turned lever frees the latch
    _set_object(s.world, "door_hinge", 0.55)
    s.step()
    task = s.snapshot()["task"]
    assert task["outcome"] == "success" and task["outcome_t"] == pytest.approx(0.12)
    assert task["lever_past_latch"] and task["latch_cleared"]
    for _ in range(3):  # the outcome holds once decided
        s.step()
    assert s.snapshot()["task"]["outcome"] == "success"
    s.reset()  # ends the episode: recorded with its outcome; the next starts undecided
    assert s.snapshot()["task"]["outcome"] is None
    for _ in range(3):
        s.step()
    s.finish_recording()
    first, second = read_recording(tmp_path / "rec")
    assert first.outcome == "success" and len(first) == 9
    assert second.outcome == "undecided" and len(second) == 3
    assert first.step["outcome"][-1] == "success" and first.step["hinge_rad"][-1] > 0.5


def test_the_page_times_out_by_the_tasks_time_limit():
    model, watch = teleop_scene("door", 0)
    watch.criteria = dataclasses.replace(watch.criteria, time_limit=0.1)
    s = TeleopSession(TeleopConfig(mode="wbc"), echo=lambda _: None, model=model, watch=watch,
                      clock=lambda: 0.0)
    for _ in range(6):
        s.step()
    task = s.snapshot()["task"]
    assert task["outcome"] == "timed_out" and task["time_left_s"] == 0.0


def test_fan_and_baton_readouts():
    from wlm.sim import SimConfig, make_world

    fan = TASKS["fan"].scene_config(0)
    with make_world(SimConfig(n_envs=1, n_threads=1), model=TASKS["fan"].model(fan)) as world:
        w = task_watch("fan", fan, TASKS["fan"].criteria)
        out = w.update(world, 0.02, 1.0)
        assert out["detent"] == 0 and not out["seated"] and out["outcome"] is None
        _set_object(world, "fan_knob", fan.detent_pitch)
        out = w.update(world, 0.04, 1.0)
        assert out["detent"] == 1 and out["seated"] and out["outcome"] == "success"
        assert out["knob_rad"] == pytest.approx(fan.detent_pitch, abs=1e-4)
    baton = TASKS["baton"].scene_config(0)
    with make_world(SimConfig(n_envs=1, n_threads=1),
                    model=TASKS["baton"].model(baton)) as world:
        w = task_watch("baton", baton, TASKS["baton"].criteria)
        out = w.update(world, 0.02, 1.0)
        assert out["held"] is False and out["held_for_s"] == 0.0
        assert out["hold_needed_s"] == 1.0 and out["off_axis_m"] > 0.1
        assert not out["holding"]
        # closing the fingers far from the baton is not holding it
        assert not w.update(world, 0.04, 0.0)["holding"]


def test_assists_started_stopped_and_overridden_open_the_door_and_are_recorded(tmp_path):
    """The door operator's phases as assists: approach (which runs on into reach), stopped;
    grasp (on into turn and pull), overridden by a key in the pull, pull called again: the door
    opens, and the recording marks the assisted steps."""
    model, watch = teleop_scene("door", 0)
    rec = teleop_recorder(tmp_path / "rec", "door", 0, "wbc")
    s = TeleopSession(TeleopConfig(mode="wbc"), echo=lambda _: None, model=model, watch=watch,
                      recorder=rec, clock=lambda: 0.0)
    assert s.snapshot()["assist"] == {"phases": ["approach", "reach", "grasp", "turn", "pull"],
                                      "phase": None}
    assert "no assist phase 'fly'" in s.handle('{"type": "assist", "phase": "fly"}')["error"]

    def run_until(cond, most: int) -> None:
        for _ in range(most):
            s.step()
            if cond():
                return
        raise AssertionError(f"not reached in {most} steps: {s.snapshot()['assist']}")

    assert s.handle('{"type": "assist", "phase": "approach"}') is None
    run_until(lambda: s.assist.phase == "grasp", 400)
    assert s.handle('{"type": "assist", "phase": null}') is None  # stop: the person holds
    s.step()
    assert s.snapshot()["assist"]["phase"] is None and abs(s.applied_commands[0]) < 0.1
    s.handle('{"type": "assist", "phase": "grasp"}')
    run_until(lambda: s.assist.phase == "pull" and s.task_state["hinge_rad"] > 0.1, 200)
    # a key press overrides: the page sends the command it adopted with vx changed
    c = s.snapshot()["command"]
    s.handle(json.dumps({"type": "command", **c, "vx": c["vx"] - 0.05}))
    assert not s.assisting
    for _ in range(5):
        s.step()
    assert s.snapshot()["command"]["vx"] == pytest.approx(c["vx"] - 0.05)
    assert s.task_state["outcome"] is None
    s.handle('{"type": "assist", "phase": "pull"}')
    run_until(lambda: s.task_state["outcome"] is not None, 300)
    assert s.task_state["outcome"] == "success" and s.task_state["latch_cleared"]
    s.finish_recording()
    (e,) = read_recording(tmp_path / "rec")
    assert e.outcome == "success"
    assisted, phase = e.step["assisted"], e.step["assist_phase"]
    assert assisted.sum() > 0.9 * len(e) and (~assisted).sum() >= 6  # the stop, the override
    assert phase[~assisted].tolist() == [None] * int((~assisted).sum())
    assert list(dict.fromkeys(phase[assisted])) == ["approach", "reach", "grasp", "turn", "pull"]


def test_the_baton_scene_offers_no_assists():
    model, watch = teleop_scene("baton", 0)
    s = TeleopSession(TeleopConfig(mode="wbc"), echo=lambda _: None, model=model, watch=watch,
                      clock=lambda: 0.0)
    assert s.snapshot()["assist"] is None
    assert "offers no assists" in s.handle('{"type": "assist", "phase": "approach"}')["error"]
