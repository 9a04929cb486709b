"""A new task or controller is one registration: the CLI, teleop and the evaluation find it.

The toy task reuses the fan's scene with an operator that only holds the nominal command and
criteria of its own (standing for 0.2 s is a success); the toy controller sends zero torques.
"""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.experiments.task_registry import TASKS, Task, register_task
from wlm.hybrid.controllers import CONTROLLERS, ControllerSpec, register_controller
from wlm.sim.disturbances import DISTURBANCE_CASES, Disturbance, disturbance, register_disturbance
from wlm.sim.registry import Registry, UnknownName
from wlm.sim.scenes.fan import FanConfig, FanRandomization, fan_model
from wlm.tasks import episode
from wlm.tasks.fan import FanCriteria
from wlm.tasks.operator import Command

runner = CliRunner()


class HoldStill:
    """The toy operator: the world's nominal command, fingers open, every step."""

    phase_name = "hold"

    def __init__(self, world):
        self.cmd = Command(world.nominal_commands(), 1.0)

    def __call__(self, _seen) -> Command:
        return self.cmd


def run_toy(controller, scene, seed, criteria, on_step=None, disturbance=None, on_reset=None):
    def judge(world, t, _op):
        return "success" if t > 0.19 else episode.failure(world, criteria, t, None)

    return episode.run_episode(controller, fan_model(scene), HoldStill, lambda w, t: None,
                               judge, lambda w: 0.0, seed, on_step,
                               disturbance or Disturbance(), on_reset)


class ZeroTorques:
    def reset(self, env_ids, state) -> None:
        pass

    def act(self, obs, state, commands):
        return np.zeros((len(obs), 12))


@pytest.fixture
def toy_task():
    register_task("toy", Task(FanConfig(), FanRandomization(), FanCriteria(time_limit=0.5),
                              run_toy, lambda base: {"stand_s": 0.2}, "peak", "peak {:.1f}",
                              model=fan_model, holding_phases=(), help="stand still"))
    yield
    TASKS.unregister("toy")


@pytest.fixture
def toy_controller():
    register_controller(ControllerSpec("toy", lambda n_envs, checkpoint=None: ZeroTorques()))
    yield
    CONTROLLERS.unregister("toy")


def test_a_registered_task_runs_through_wlm_task(toy_task):
    r = runner.invoke(app, ["task", "toy", "-n", "1", "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output.strip().splitlines()[-1])
    assert summary["task"] == "toy" and summary["criteria"] == {"stand_s": 0.2}
    assert summary["success_rate"] == 1.0 and summary["rows"][0]["time"] == pytest.approx(0.2)
    assert "toy (stand still)" in runner.invoke(app, ["task", "--help"]).output


def test_a_registered_task_is_a_teleop_scene(toy_task, tmp_path):
    script = tmp_path / "s.jsonl"
    script.write_text(json.dumps({"t": 0.0, "vx": 0.0}) + "\n")
    r = runner.invoke(app, ["teleop", "--scene", "toy", "--script", str(script), "--seconds", "1",
                            "--port", "0", "--mode", "wbc"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output.strip().splitlines()[-1])
    assert summary["outcome"] == "timed_out"  # the fan scene's watch by the toy's 0.5 s limit


def test_an_unregistered_task_or_scene_is_a_usage_error():
    r = runner.invoke(app, ["task", "toy", "-n", "1"])
    assert r.exit_code == 2 and "unknown task 'toy'; one of door, door_push, fan, baton" in r.output


def test_a_registered_controller_runs_through_wlm_eval(toy_controller):
    r = runner.invoke(app, ["eval", "-c", "toy", "-n", "1", "--steps", "5", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output.strip().splitlines()[-1])["controller"] == "toy"
    assert "toy" in runner.invoke(app, ["eval", "--help"]).output


def test_a_registered_disturbance_is_a_named_case():
    register_disturbance(Disturbance("shove", push_impulse=3.0))
    try:
        assert disturbance("shove").push_impulse == 3.0 and "shove" in DISTURBANCE_CASES
        with pytest.raises(ValueError, match="registered already"):
            register_disturbance(Disturbance("shove"))
    finally:
        DISTURBANCE_CASES.unregister("shove")
    with pytest.raises(KeyError, match="unknown disturbance 'shove'"):
        disturbance("shove")


def test_a_registry_reads_as_a_mapping_and_names_what_it_holds():
    reg: Registry[int] = Registry("widget")
    reg.register("a", 1)
    reg.register("b-2", 2)
    assert list(reg) == ["a", "b-2"] and dict(reg) == {"a": 1, "b-2": 2} and len(reg) == 2
    with pytest.raises(UnknownName) as err:
        reg["c"]
    assert str(err.value) == "unknown widget 'c'; one of a, b-2"
    with pytest.raises(ValueError, match="letters, digits"):
        reg.register("a b", 3)
