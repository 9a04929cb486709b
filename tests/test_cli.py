"""The `wlm` command line: each job runs small, and bad arguments fail clearly."""

import json

from typer.testing import CliRunner

from experiments.cli import app

runner = CliRunner()


def test_bench_sim_prints_the_ratio_as_json():
    r = runner.invoke(app, ["bench", "sim", "--envs", "4", "--steps", "3", "--repeats", "1", "--json"])
    assert r.exit_code == 0, r.output
    figures = json.loads(r.output.strip().splitlines()[-1])
    assert figures["ratio"] > 0 and figures["n_envs"] == 4


def test_demo_prints_the_metrics_table():
    r = runner.invoke(app, ["demo", "-n", "1", "--steps", "30"])
    assert r.exit_code == 0, r.output
    assert "falls [%]" in r.output and "vx RMSE" in r.output


def test_eval_wbc_json():
    r = runner.invoke(app, ["eval", "--controller", "wbc", "-n", "1", "--steps", "20", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["episodes"] == 3 and out["falls_pct"] == 0.0


def test_bad_arguments_fail_with_a_message(tmp_path):
    r = runner.invoke(app, ["eval", "--controller", "mpc"])
    assert r.exit_code == 2 and "mpc" in r.output
    r = runner.invoke(app, ["eval", "--controller", "policy", "--checkpoint", str(tmp_path / "x.pt")])
    assert r.exit_code == 2 and "no checkpoint" in r.output
    r = runner.invoke(app, ["bench", "sim", "--envs", "0"])
    assert r.exit_code == 2
