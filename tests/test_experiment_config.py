"""The experiments' configs are typed and strict; `--set` overrides them; the run folder records
the config as written, so committed result folders keep their digests."""

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.experiments.experiment import available, experiment_typed, load_config
from wlm.experiments.experiment_config import KINDS
from wlm.experiments.experiment_paths import CONFIG_DIR
from wlm.learning.config import ConfigError

runner = CliRunner()
RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"


@pytest.mark.parametrize("name", available())
def test_every_committed_config_loads_typed_and_records_as_written(name):
    for tiny in (False, True):
        cfg = experiment_typed(name, tiny)
        assert isinstance(cfg, KINDS[cfg.kind]) and cfg.name == name
    raw = tomllib.loads((CONFIG_DIR / f"{name}.toml").read_text())
    raw.pop("tiny", None)
    assert load_config(name) == {**raw, "name": name}  # no defaults filled in


def test_a_committed_result_folder_records_its_config_unchanged():
    folder = RESULTS / "balance" / "config.json"
    if not folder.is_file():
        pytest.skip("no committed balance result folder")
    assert json.loads(folder.read_text())["config"] == load_config("balance")


def test_set_overrides_a_key_and_a_list_entry():
    cfg = experiment_typed("balance", overrides=("repetitions=3", "controllers.1.label='x'"))
    assert cfg.repetitions == 3 and cfg.controllers[1].label == "x"
    assert load_config("balance", overrides=("seed=4",))["seed"] == 4


@pytest.mark.parametrize("setting, message", [
    ("repetitionz=3", "unknown key(s) 'repetitionz'"),
    ("repetitions=0", "repetitions must be > 0"),
    ("seed=abc", "seed: expected an integer"),
    ("controllers.0.controller=nope", "unknown controller 'nope'"),
    ("controllers.9.label=x", "has entries 0..3"),
    ("disturbances=['shaken']", "unknown disturbance 'shaken'"),
])
def test_a_bad_set_is_one_error_line_exit_2(setting, message, tmp_path):
    r = runner.invoke(app, ["experiment", "balance", "--tiny", "--set", setting, "-o",
                            str(tmp_path / "out")])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), r.output
    assert message in lines[0]
    assert not (tmp_path / "out").exists()


def test_an_unknown_task_in_a_tasks_config_is_refused():
    with pytest.raises(ConfigError, match="unknown task 'kitchen'"):
        experiment_typed("tasks", overrides=("tasks=['kitchen']",))
