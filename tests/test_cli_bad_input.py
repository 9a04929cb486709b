"""Bad input to `wlm`: each case fails with exit code 2 and one line naming the problem, before
any work starts."""

import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.learning.bc_pipeline import BCRunConfig
from wlm.learning.config import read_config_file

runner = CliRunner()


def _error_line(r) -> str:
    """The one error line of a failed run (usage errors add typer's usage hint above it)."""
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.lower().startswith("error:")]
    assert len(lines) == 1, r.output
    return lines[0]


def test_negative_seed():
    assert "--seed" in _error_line(runner.invoke(app, ["eval", "--seed", "-1"]))


def test_generate_output_under_a_file_is_refused_before_the_rollouts(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker / "sub" / "expert.h5"
    line = _error_line(runner.invoke(app, ["generate", "-n", "1", "--steps", "2", "-o", str(out)]))
    assert "--out" in line and "is a file" in line
    assert not (tmp_path / "file.parts").exists()


def test_eval_output_that_is_a_folder(tmp_path):
    line = _error_line(runner.invoke(app, ["eval", "-n", "1", "--steps", "2", "-o", str(tmp_path)]))
    assert "--out" in line and "folder" in line


def test_non_finite_number():
    line = _error_line(runner.invoke(app, ["teleop", "--seconds", "inf"]))
    assert "--seconds" in line and "finite" in line
    assert "--seconds" in _error_line(runner.invoke(app, ["teleop", "--seconds", "nan"]))


def test_out_of_range_count():
    assert "--episodes" in _error_line(runner.invoke(app, ["eval", "-n", "100000"]))


def test_eval_empty_checkpoint(tmp_path):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    r = runner.invoke(app, ["eval", "-c", "policy", "--checkpoint", str(empty)])
    assert "empty file" in _error_line(r) and len(r.output.strip().splitlines()) == 1


def test_eval_corrupt_checkpoint(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip archive" * 10)
    r = runner.invoke(app, ["eval", "-c", "hybrid", "--checkpoint", str(corrupt)])
    assert "not a readable checkpoint" in _error_line(r) and len(r.output.strip().splitlines()) == 1


def test_config_value_of_the_wrong_type(tmp_path):
    cfg = tmp_path / "bc.yaml"
    cfg.write_text("bc:\n  learning_rate: fast\n")
    r = runner.invoke(app, ["bc", "--config", str(cfg), "--runs-dir", str(tmp_path / "runs")])
    line = _error_line(r)
    assert "BCConfig.learning_rate" in line and "expected a number" in line
    assert not (tmp_path / "runs").exists()


def test_config_nan(tmp_path):
    cfg = tmp_path / "bc.yaml"
    cfg.write_text("bc:\n  learning_rate: .nan\n")
    r = runner.invoke(app, ["bc", "--config", str(cfg), "--runs-dir", str(tmp_path / "runs")])
    assert "NaN" in _error_line(r)


def test_malformed_config_file(tmp_path):
    cfg = tmp_path / "bc.yaml"
    cfg.write_text("bc: [epochs: 3\n")
    r = runner.invoke(app, ["bc", "--config", str(cfg), "--runs-dir", str(tmp_path / "runs")])
    assert "not valid YAML" in _error_line(r) and "line 2" in r.output
    assert len(r.output.strip().splitlines()) == 1


@pytest.mark.parametrize("command, body, names", [
    ("train", "ppo:\n  learning_rate: -1\n", "PPOConfig.learning_rate must be > 0"),
    ("train", "ppo:\n  num_mini_batches: 0\n", "PPOConfig.num_mini_batches must be > 0"),
    ("train", "ppo:\n  min_learning_rate: 0.1\n  max_learning_rate: 0.01\n",
     "PPOConfig.learning_rate_bounds must be (low, high)"),
    ("train", "env:\n  vx_range: [1.0, -1.0]\n", "EnvConfig.vx_range must be (low, high)"),
    ("train", "env:\n  still_fraction: 0.6\n  turn_fraction: 0.6\n",
     "EnvConfig.still_fraction + turn_fraction must be <= 1"),
    ("train", "network:\n  actor_hidden: [64, 0]\n", "NetworkConfig.actor_hidden must be > 0"),
    ("train", "network:\n  activation: relux\n", "NetworkConfig.activation must be one of"),
    ("train", "run:\n  init_std: -0.1\n", "RunConfig.init_std must be > 0"),
    ("bc", "bc:\n  epochs: 0\n", "BCConfig.epochs must be > 0"),
    ("bc", "dagger:\n  beta0: 3\n", "DaggerConfig.beta0 must be in [0, 1]"),
    ("bc", "expert:\n  n_envs: -2\n", "RolloutConfig.n_envs must be > 0"),
    ("bc", "expert_controller: policy\n", "'policy' is not a whole-body controller; one of wbc"),
])
def test_config_value_out_of_range(tmp_path, command, body, names):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(body)
    r = runner.invoke(app, [command, "--config", str(cfg), "--runs-dir", str(tmp_path / "runs")])
    assert names in _error_line(r)
    assert not (tmp_path / "runs").exists()


def test_yaml_exponent_without_a_dot_reads_as_a_float(tmp_path):
    cfg = tmp_path / "bc.yaml"
    cfg.write_text("bc:\n  learning_rate: 1e-3\n  epochs: 4\n")
    data = read_config_file(cfg)
    assert data["bc"]["learning_rate"] == "1e-3"  # YAML 1.1 reads it as a string
    parsed = BCRunConfig.from_dict(data)
    assert parsed.bc.learning_rate == pytest.approx(1e-3) and isinstance(parsed.bc.learning_rate, float)
    with pytest.raises(ValueError, match="BCConfig.epochs: expected an integer"):
        BCRunConfig.from_dict({"bc": {"epochs": 2.5}})


def test_teleop_port_in_use_is_refused_before_anything_starts():
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = runner.invoke(app, ["teleop", "--port", str(port), "--seconds", "1"])
    line = _error_line(r)
    assert f"port {port} on 127.0.0.1 is in use" in line and "--port 0" in line


def test_the_cloning_expert_is_the_named_wbc_preset():
    from wlm.experiments.bc_cli import expert_factory
    from wlm.wbc.config import WbcConfig

    expert = expert_factory("wbc_offset")(2)
    assert expert.n_envs == 2 and expert.cfg == WbcConfig.preset("offset") != WbcConfig()
