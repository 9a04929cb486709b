"""Bad input to `wlm`, second round: every refusal is exit code 2 and exactly one `error:` line
(typer's usage errors included), before any work and without leaving a run folder behind."""

import os

import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app

runner = CliRunner()


def _only_line(r) -> str:
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.mark.parametrize("args, names", [
    (["eval", "--seed", "-1"], "--seed"),
    (["eval", "--bogus"], "--bogus"),
    (["nosuch"], "nosuch"),
    (["bench", "sim", "--envs", "0"], "--envs"),
])
def test_usage_errors_are_one_error_line(args, names):
    assert names in _only_line(runner.invoke(app, args))


@pytest.fixture
def bad_checkpoints(tmp_path):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    noise = tmp_path / "noise.pt"
    noise.write_bytes(os.urandom(4096))
    return {"missing": tmp_path / "missing.pt", "empty": empty, "noise": noise}


@pytest.mark.parametrize("which", ["missing", "empty", "noise"])
def test_teleop_refuses_a_checkpoint_it_cannot_load(bad_checkpoints, which):
    path = bad_checkpoints[which]
    line = _only_line(runner.invoke(app, ["teleop", "--port", "0", "--seconds", "0.1",
                                          "--checkpoint", str(path)]))
    assert str(path) in line
    assert "weights_only" not in line  # torch's advice would run the file's code


@pytest.mark.parametrize("which", ["empty", "noise"])
def test_train_refuses_an_unreadable_init_checkpoint_and_leaves_no_run_folder(
        tmp_path, bad_checkpoints, which):
    path = bad_checkpoints[which]
    runs = tmp_path / "runs"
    line = _only_line(runner.invoke(app, ["train", "--init-from", str(path), "--iterations", "1",
                                          "--runs-dir", str(runs), "--name", "x"]))
    assert "not a readable checkpoint" in line and "weights_only" not in line
    assert not (runs / "x").exists()


BIG_SEED = str(2**63)  # one past what numpy's generators take


@pytest.mark.parametrize("args", [
    ["generate", "-n", "1", "--steps", "2"],
    ["eval", "-n", "1", "--steps", "2"],
    ["task", "door", "-n", "1"],
    ["teleop", "--port", "0", "--seconds", "0.1"],
    ["bc", "--epochs", "1"],
    ["train", "--iterations", "1"],
    ["experiment", "comparison", "--tiny"],
])
def test_a_seed_of_2_to_the_63_is_refused_up_front(tmp_path, monkeypatch, args):
    monkeypatch.chdir(tmp_path)  # anything a late refusal wrote would land here
    r = runner.invoke(app, [*args, "--seed", BIG_SEED], catch_exceptions=False)
    assert "--seed" in _only_line(r)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("text, field", [
    ("ppo:\n  learning_rate: .inf\n", "learning_rate"),
    ("ppo:\n  learning_rate: -.inf\n", "learning_rate"),
    ("ppo:\n  learning_rate: .nan\n", "learning_rate"),
    ("run:\n  seed: 9223372036854775808\n", "seed"),
])
def test_config_values_numpy_cannot_hold_are_refused(tmp_path, text, field):
    from wlm.learning.config import ConfigError, read_config_file
    from wlm.learning.train_config import TrainConfig

    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=field):
        TrainConfig.from_dict(read_config_file(path))
    runs = tmp_path / "runs"
    line = _only_line(runner.invoke(app, ["train", "--config", str(path), "--iterations", "1",
                                          "--runs-dir", str(runs), "--name", "x"]))
    assert field in line and not runs.exists()
    line = _only_line(runner.invoke(app, ["bench", "train", "--config", str(path),
                                          "--repeats", "1"]))
    assert field in line


def test_refused_runs_leave_no_run_folder(tmp_path):
    from wlm.learning.policy import default_checkpoint

    runs = tmp_path / "runs"
    small = tmp_path / "small.yaml"  # an actor the shipped checkpoint does not fit
    small.write_text("network:\n  actor_hidden: [64, 64]\nenv:\n  n_envs: 2\n")
    line = _only_line(runner.invoke(app, ["train", "--config", str(small), "--init-from",
                                          str(default_checkpoint()), "--iterations", "1",
                                          "--runs-dir", str(runs), "--name", "t"]))
    assert "actor architecture differs" in line and not (runs / "t").exists()
    data = tmp_path / "bad.h5"
    data.write_bytes(b"not an HDF5 file")
    line = _only_line(runner.invoke(app, ["bc", "--data", str(data), "--runs-dir", str(runs),
                                          "--name", "b"]))
    assert "bad.h5" in line and not (runs / "b").exists()


def test_train_init_from_a_torchscript_export_is_named_as_such(tmp_path):
    from wlm.learning.policy import default_checkpoint

    ts = default_checkpoint().with_suffix(".ts")
    runs = tmp_path / "runs"
    line = _only_line(runner.invoke(app, ["train", "--init-from", str(ts), "--iterations", "1",
                                          "--runs-dir", str(runs), "--name", "x"]))
    assert "TorchScript" in line and not runs.exists()


def test_binary_files_given_as_text_and_unwritable_outputs_are_one_error_line(tmp_path):
    noise = tmp_path / "noise.bin"
    noise.write_bytes(bytes(range(128, 256)) * 8)
    line = _only_line(runner.invoke(app, ["teleop", "--port", "0", "--script", str(noise)]))
    assert "not a text file" in line
    line = _only_line(runner.invoke(app, ["bench", "train", "--config", str(noise)]))
    assert str(noise) in line and "not a text file" in line
    if os.geteuid() != 0:
        return  # the rest needs a path that passes the write check and still fails
    # /proc takes no new files, though it looks writable to root
    r = runner.invoke(app, ["export", "-f", "torchscript", "-o", "/proc/wlm-export.ts"])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 1 and lines == ["error: /proc/wlm-export.ts: No such file or directory"], r.output


def test_the_checkpoint_sweep_script_refuses_a_seed_of_2_to_the_63(capsys):
    from wlm.experiments.checkpoint_sweep import main

    with pytest.raises(SystemExit) as stop:
        main(["runs/x", "-o", "out.json", "--seed", BIG_SEED])
    assert stop.value.code == 2 and "2**63" in capsys.readouterr().err
