"""Every experiment config runs at its tiny budget and writes sane outputs."""

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.experiments.experiment import available, load_config

runner = CliRunner()

PHYSICAL_BOUNDS = {"falls_pct": (0, 100), "vx_rmse": (0, 5), "wz_rmse": (0, 5),
                   "gripper_err_median_m": (0, 2), "energy_per_step": (0, 1e6)}


@pytest.mark.parametrize("name", [n for n in available() if n not in ("ablation", "ablation_scratch", "tasks", "tasks_disturbed")])
def test_tiny_experiment_outputs(name, tmp_path):
    out = tmp_path / name
    r = runner.invoke(app, ["experiment", name, "--tiny", "--out", str(out)])
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "config.json").read_text())
    assert "versions" in meta and "hardware" in meta
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and {"controller", "falls_pct", "vx_rmse", "cost_arm_joint_limit"} <= set(rows[0])
    for row in rows:
        for key, (lo, hi) in PHYSICAL_BOUNDS.items():
            v = float(row[key])
            assert np.isfinite(v) and lo <= v <= hi, (key, v)
    assert list(out.glob("tracking_*.png")) and list(out.glob("distributions_*.png"))
    # a second run resumes: every cell is already done, nothing is recomputed
    stamp = {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*.csv")}
    r = runner.invoke(app, ["experiment", name, "--tiny", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert stamp == {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*.csv")}


def test_report_gathers_runs(tmp_path):
    runner.invoke(app, ["experiment", "comparison", "--tiny", "--out", str(tmp_path / "comparison")])
    (tmp_path / "a_training_run").mkdir()  # results may hold a training run: not a section
    (tmp_path / "a_training_run" / "config.json").write_text('{"run": {}}')
    r = runner.invoke(app, ["experiment", "report", "--results", str(tmp_path)])
    assert r.exit_code == 0, r.output
    text = (tmp_path / "REPORT.md").read_text()
    assert "Hardware" in text and "| WBC |" in text and "tracking_nominal.png" in text
    assert "a_training_run" not in text


def test_unknown_experiment_and_changed_config(tmp_path):
    r = runner.invoke(app, ["experiment", "nope"])
    assert r.exit_code == 2 and "available" in r.output
    out = tmp_path / "c"
    assert runner.invoke(app, ["experiment", "comparison", "--tiny", "--out", str(out)]).exit_code == 0
    r = runner.invoke(app, ["experiment", "comparison", "--tiny", "--steps", "61", "--out", str(out)])
    assert r.exit_code == 2 and "another config" in r.output  # one usage line, no traceback


@pytest.mark.parametrize("name", ["ablation", "ablation_scratch"])
def test_tiny_ablation_writes_curves_and_table(name, tmp_path):
    out = tmp_path / name
    r = runner.invoke(app, ["experiment", name, "--tiny", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "curve_reward.png").exists() and (out / "curve_action_std.png").exists()
    assert (out / "arm_limit_exceedance.png").exists()
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    n_variants = len(load_config(name)["variants"])
    assert len(rows) == n_variants and all("falls_pct_range" in row for row in rows)
    # every run trained on the config the experiment names, and was trained once
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == n_variants
    for run_dir in runs:
        saved = json.loads((run_dir / "config.json").read_text())
        assert saved["run"]["iterations"] == 2 and saved["env"]["n_envs"] == 4
        assert (saved["run"]["init_from"] is None) == (name == "ablation_scratch" or "scratch" in run_dir.name)
        cur = saved["env"]["curriculum"]
        assert (cur["start_std"] == cur["max_std"]) == ("no_curriculum" in run_dir.name)
    for row in rows:  # falls are bounded; tracking may be NaN for a variant that never stood
        assert 0 <= float(row["falls_pct"]) <= 100


def test_summary_reports_the_hybrids_policy_share(tmp_path):
    from wlm.experiments.comparison import supervisor_rows, write_summary
    from wlm.experiments.run_folder import RunFolder

    rows = [{"controller": "WBC", "disturbance": "nominal", "falls_pct": 0.0},
            {"controller": "Hybrid", "disturbance": "nominal", "falls_pct": 2.0,
             "controller_fallback_fraction": 0.25, "controller_arm_only_fraction": 0.2,
             "controller_switches_to_fallback": 3, "controller_switches_to_primary": 2,
             "controller_trips_centroid": 5}]
    hybrid = supervisor_rows(rows)
    assert [r["controller"] for r in hybrid] == ["Hybrid"]
    assert hybrid[0]["policy_share_pct"] == pytest.approx(75.0)
    assert hybrid[0]["policy_balance_share_pct"] == pytest.approx(95.0)  # arm-only: it balances
    folder = RunFolder.open(tmp_path / "run", {"kind": "test"})
    write_summary(folder, rows)
    text = (tmp_path / "run" / "summary.md").read_text()
    assert "Supervisor" in text and "controller_trips_centroid" in text and "| 75 |" in text


def test_seed_override_makes_another_run_and_paths_are_the_repositorys(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative checkpoint paths in configs are the repository's
    r = runner.invoke(app, ["experiment", "comparison", "--tiny", "--seed", "3", "-o",
                            str(tmp_path / "s3")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "s3" / "config.json").read_text())["config"]["seed"] == 3
    r = runner.invoke(app, ["experiment", "comparison", "--tiny", "--seed", "4", "-o",
                            str(tmp_path / "s3")])
    assert r.exit_code == 2 and "another config" in r.output


def test_tiny_tasks_experiment_writes_table_filmstrip_and_resumes(tmp_path):
    out = tmp_path / "tasks"
    r = runner.invoke(app, ["experiment", "tasks", "--tiny", "--out", str(out)])
    assert r.exit_code == 0, r.output
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["controller"] for r in rows} == {"WBC", "AC-PPO (shipped)", "Hybrid"}
    for row in rows:
        assert 0 <= float(row["success_pct"]) <= 100 and int(row["episodes"]) == 2
        outcomes = sum(int(row[k]) for k in ("fell", "constraint_tripped", "dropped", "timed_out"))
        assert outcomes + round(float(row["success_pct"]) / 50) == 2  # every episode counted once
    assert (out / "filmstrip_fan.png").stat().st_size > 10_000
    assert "success_pct" in (out / "summary.md").read_text()
    stamp = {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*.csv")}
    assert runner.invoke(app, ["experiment", "tasks", "--tiny", "--out", str(out)]).exit_code == 0
    assert stamp == {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*.csv")}


def test_tiny_disturbed_tasks_give_the_disturbance_and_the_hybrids_shares(tmp_path):
    """Under a 2-step latency the WBC falls and the hybrid's base goes to the policy on the
    measured delay while the WBC keeps the arm."""
    out = tmp_path / "tasks_disturbed"
    r = runner.invoke(app, ["experiment", "tasks_disturbed", "--tiny", "--out", str(out)])
    assert r.exit_code == 0, r.output
    with open(out / "summary.csv") as fh:
        rows = {row["controller"]: row for row in csv.DictReader(fh)}
    assert {row["disturbance"] for row in rows.values()} == {"latency_2steps"}
    assert rows["WBC"]["fell"] == "1"
    hybrid = rows["Hybrid"]
    assert float(hybrid["base_wbc_pct"]) < 10 and float(hybrid["arm_wbc_pct"]) > 90
    assert "delay" in hybrid["switched_by"]
    assert rows["WBC"]["base_wbc_pct"] == ""  # a single controller has no shares


def test_a_misspelt_config_key_is_refused_before_any_work(tmp_path, monkeypatch):
    import wlm.experiments.experiment as ex

    (tmp_path / "typo.toml").write_text('kind = "comparison"\nrepetitons = 4\n'
                                        '[[controllers]]\nlabel = "WBC"\ncontroller = "wbc"\n')
    (tmp_path / "typo2.toml").write_text('kind = "comparison"\n[[controllers]]\nlabel = "W"\n'
                                         'controler = "wbc"\n')
    monkeypatch.setattr(ex, "CONFIG_DIR", tmp_path)
    r = runner.invoke(app, ["experiment", "typo", "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "repetitons" in r.output and "repetitions" in r.output
    assert not (tmp_path / "out").exists()
    r = runner.invoke(app, ["experiment", "typo2", "--out", str(tmp_path / "out2")])
    assert r.exit_code == 2 and "controler" in r.output


def test_a_comparison_with_orientations_commands_the_hand_to_turn(tmp_path):
    from wlm.experiments import comparison

    base = {"kind": "comparison", "repetitions": 1, "steps": 200, "seed": 0,
            "controllers": [{"label": "WBC", "controller": "wbc"}]}
    errors = {}
    for turn in (False, True):
        out = comparison.run({**base, "orientations": turn}, tmp_path / str(turn), progress=False,
                             echo=lambda *a: None)
        with open(out / "summary.csv") as fh:
            errors[turn] = float(next(csv.DictReader(fh))["gripper_rot_err_median_rad"])
    assert errors[True] > 1.5 * errors[False], errors  # the hand lags its turning command
