"""Recorded sessions (learning.recording): `wlm teleop --record-dataset` and `wlm task
--record-dataset` write one HDF5 file per episode that replays open-loop to the recorded
observations, survives a kill of the session, and trains `wlm bc --data`."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.experiments.task import scene_model_of, teleop_recorder, teleop_scene
from wlm.hybrid.script import load_script
from wlm.learning.recording import read_recording, replay
from support import wait_until

REPO = Path(__file__).resolve().parents[1]
# drive, reset twice; hybrid: the policy drives and the WBC takes the layers it is handed
SCRIPT = "\n".join(json.dumps(e) for e in [
    {"t": 0.0, "mode": "hybrid", "vx": 0.3, "gripper": 1.0},
    {"t": 0.6, "reset": True, "vx": -0.2, "target": [0.3, 0.05, 0.2]},
    {"t": 1.2, "reset": True, "vx": 0.2, "wz": 0.2, "gripper": 0.0}])


@pytest.fixture(scope="module")
def teleop_recording(tmp_path_factory):
    """A scripted teleop session in the door scene, recorded: (folder, session)."""
    from wlm.hybrid.teleop import TeleopConfig, TeleopSession

    tmp = tmp_path_factory.mktemp("teleop_rec")
    (tmp / "s.jsonl").write_text(SCRIPT)
    model, watch = teleop_scene("door", 0)
    recorder = teleop_recorder(tmp / "rec", "door", 0, "hybrid")
    s = TeleopSession(TeleopConfig(mode="hybrid", seconds=1.8),
                      script=load_script(tmp / "s.jsonl"), echo=lambda _: None, model=model,
                      watch=watch, recorder=recorder)
    while not s.finished:
        s.step()
    s.finish_recording()
    return tmp / "rec", s


def test_a_scripted_teleop_session_records_every_episode_and_each_replays(teleop_recording):
    folder, session = teleop_recording
    episodes = read_recording(folder)
    # two resets: the episode before each and the one after the last
    assert [len(e) for e in episodes] == [30, 30, 30]
    assert [e.attrs["session_t"] for e in episodes] == [0.0, 0.6, 1.2]
    assert episodes[0].scene["task"] == "door" and "hinge_rad" in episodes[0].step
    starts = [e.world_init["state"][0] for e in episodes]
    assert not np.array_equal(starts[0], starts[1])  # a reset draws a fresh initial state
    for e in episodes:
        assert e.attrs["source"] == "teleop" and e.outcome == "undecided"
        assert set(e.step["mode"]) == {"hybrid"}
        # the hybrid's per-layer source: the policy supplies some entries, the WBC others
        assert e.wbc_source.any() and not e.wbc_source.all()
        r = replay(e, scene_model_of(e.scene))
        # open-loop, bit for bit in the states; the observations as stored (float32)
        np.testing.assert_array_equal(r["states"], e.demo.states)
        np.testing.assert_allclose(r["next_obs"], e.demo.next_obs, rtol=0, atol=1e-5)
        np.testing.assert_allclose(r["rewards"], e.demo.rewards, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(r["costs"], e.demo.costs, rtol=1e-6, atol=1e-6)
    # the recorded commands are the script's (vx of each episode)
    assert [round(float(e.demo.commands[5, 0]), 3) for e in episodes] == [0.3, -0.2, 0.2]
    assert episodes[2].demo.commands[5, 1] == pytest.approx(0.2)
    assert set(episodes[2].gripper_opening) == {0.0}


def test_replay_from_another_state_does_not_reproduce(teleop_recording):
    """The replay test can fail: a nudged initial state leaves the recorded path."""
    folder, _ = teleop_recording
    e = read_recording(folder)[0]
    e.world_init["state"][0, 1] += 1e-3  # base x [m]
    r = replay(e, scene_model_of(e.scene))
    assert np.abs(r["states"] - e.demo.states).max() > 1e-4


def test_wlm_task_records_every_episode_with_its_outcome_and_measures(tmp_path):
    folder = tmp_path / "door"
    r = CliRunner().invoke(app, ["task", "door", "-n", "1", "--json", "--record-dataset",
                                 str(folder)])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output.strip().splitlines()[-1])
    row = summary["rows"][0]
    (e,) = read_recording(folder)
    assert e.path.name == "episode_00000.h5"
    assert e.outcome == row["outcome"] == "success"
    assert e.attrs["source"] == "task" and e.attrs["controller"] == "wbc"
    assert e.wbc_source.all()  # the WBC acted on every step
    assert len(e) * 0.02 == pytest.approx(row["time"], abs=1e-6)
    assert e.step["hinge_rad"].max() == pytest.approx(row["max_hinge"], abs=1e-4)
    assert e.step["outcome"][-1] == "success" and e.step["outcome"][0] is None
    assert e.step["latch_cleared"][-1] and not e.step["latch_cleared"][0]
    assert list(dict.fromkeys(e.step["phase"])) == ["approach", "reach", "grasp", "turn", "pull"]
    assert list(json.loads(e.attrs["phases"])) == ["approach", "reach", "grasp", "turn", "pull"]
    rp = replay(e, scene_model_of(e.scene))
    np.testing.assert_array_equal(rp["states"], e.demo.states)


def test_a_policy_task_recording_marks_no_step_as_the_wbcs_and_is_relabelled(tmp_path):
    """The learner's own episodes in a task scene are DAgger data: the WBC must relabel every
    step, not take the policy's actions for its own."""
    from wlm.experiments.bc_cli import expert_factory
    from wlm.learning.recording import recording_transitions

    folder = tmp_path / "fan"
    r = CliRunner().invoke(app, ["task", "fan", "-c", "policy", "-n", "1", "--json",
                                 "--workers", "1", "--record-dataset", str(folder)])
    assert r.exit_code == 0, r.output
    (e,) = read_recording(folder)
    assert e.attrs["controller"] == "policy" and not e.wbc_source.any()
    data = recording_transitions([folder], expert_factory("wbc"), echo=lambda _: None)
    assert len(data) == len(e)
    # the WBC's labels, not the recorded actions
    assert np.abs(data.actions - e.demo.actions.astype(np.float32)).max() > 1e-2


def _kill_tree(proc):
    import psutil

    try:
        kids = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        kids = []
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    for k in kids:
        try:
            k.kill()
        except psutil.NoSuchProcess:
            pass


def test_a_killed_teleop_recording_keeps_its_finished_episodes(tmp_path):
    script = tmp_path / "resets.jsonl"
    script.write_text("\n".join(json.dumps({"t": round(0.3 * k, 2), "vx": 0.1,
                                            **({"reset": True} if k else {})})
                                for k in range(40)))
    folder = tmp_path / "rec"
    out = open(tmp_path / "stdout.txt", "w+")
    proc = subprocess.Popen([sys.executable, "-c", "from wlm.experiments.cli import app; app()",
                             "teleop", "--mode", "wbc", "--port", "0", "--script", str(script),
                             "--record-dataset", str(folder)],
                            cwd=REPO, stdout=out, stderr=subprocess.DEVNULL, text=True)
    try:
        wait_until(lambda: len(list(folder.glob("episode_*.h5"))) >= 3
                   or proc.poll() is not None, 120, "three recorded episodes")
        assert proc.poll() is None, Path(out.name).read_text()
    finally:
        _kill_tree(proc)
        out.close()
    episodes = read_recording(folder)
    assert len(episodes) >= 3
    assert all(len(e) == 15 for e in episodes)  # 0.3 s at 50 Hz each, none cut short
    assert [int(e.attrs["episode"]) for e in episodes] == list(range(len(episodes)))
    assert all(p.name.startswith("episode_") or p.name.startswith(".") for p in folder.iterdir())
    # a new session in the same folder numbers on
    rec = teleop_recorder(folder, None, 0, "wbc")
    assert rec.next_index == len(episodes)


@pytest.mark.parametrize("command", [["task", "door", "-n", "1"],
                                     ["teleop", "--port", "0", "--seconds", "0.1"]])
def test_an_unwritable_record_dataset_folder_is_exit_2_with_one_error_line(tmp_path, command):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    r = CliRunner().invoke(app, [*command, "--record-dataset", str(blocker / "rec")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "--record-dataset" in lines[0]
    assert "is a file" in lines[0]


def test_bc_trains_on_a_recording_with_the_wbc_relabelling_what_it_did_not_act(
        teleop_recording, tmp_path):
    from wlm.experiments.bc_cli import expert_factory
    from wlm.learning.bc import BCConfig, DaggerConfig
    from wlm.learning.bc_pipeline import BCRunConfig, run_behavior_cloning
    from wlm.learning.recording import recording_transitions

    folder, _ = teleop_recording
    data = recording_transitions([folder], expert_factory("wbc"), echo=lambda _: None)
    episodes = read_recording(folder)
    recorded = np.concatenate([e.demo.actions for e in episodes]).astype(np.float32)
    source = np.concatenate([e.wbc_source for e in episodes])
    assert len(data) == len(recorded) == 90
    np.testing.assert_array_equal(data.actions[source], recorded[source])
    assert np.abs(data.actions[~source] - recorded[~source]).max() > 1e-3  # the WBC's labels

    cfg = BCRunConfig(bc=BCConfig(epochs=30, batch_size=32, holdout_fraction=0.0, seed=0),
                      dagger=DaggerConfig(rounds=0))
    summary = run_behavior_cloning(cfg, tmp_path / "bc", expert_factory=expert_factory("wbc"),
                                   data_path=[folder], progress=False, echo=lambda _: None)
    assert summary["recorded_transitions"] == 90 and "expert_rollout" not in summary
    metrics = json.loads((tmp_path / "bc" / "bc_metrics.json").read_text())
    assert metrics["bc"]["train_loss"] < 0.5 * _first_epoch_loss(tmp_path / "bc")


def _first_epoch_loss(run: Path) -> float:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    return acc.Scalars("bc/train_loss")[0].value


def test_bc_cli_refuses_a_folder_without_episodes(tmp_path):
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(app, ["bc", "--data", str(tmp_path / "empty"), "--runs-dir",
                                 str(tmp_path / "runs")])
    assert r.exit_code == 2 and "no recorded episodes" in r.output


def test_wlm_bc_mixes_a_recording_with_freshly_flown_expert_data(teleop_recording, tmp_path):
    folder, _ = teleop_recording
    r = CliRunner().invoke(app, ["bc", "--data", str(folder), "--with-expert", "--expert-steps",
                                 "5", "--envs", "2", "--epochs", "2", "--dagger", "0",
                                 "--runs-dir", str(tmp_path / "runs"), "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout.strip().splitlines()[-1])  # progress goes to stderr
    assert summary["recorded_transitions"] == 90 and "expert_rollout" in summary
    assert summary["data"][0] == "10 expert transitions flown now"
    assert (tmp_path / "runs" / "bc" / "bc.pt").is_file()
