"""The `wlm` command line: each job runs small, and bad arguments fail clearly."""

import json

from typer.testing import CliRunner

from wlm.experiments.cli import app

runner = CliRunner()


def test_bench_sim_prints_the_ratio_as_json():
    r = runner.invoke(app, ["bench", "sim", "--envs", "4", "--steps", "3", "--repeats", "1", "--json"])
    assert r.exit_code == 0, r.output
    figures = json.loads(r.output.strip().splitlines()[-1])
    assert figures["ratio"] > 0 and figures["n_envs"] == 4 and figures["driver"] == "policy"
    assert {"ratio_min", "ratio_max", "standing_fraction"} <= set(figures)


def test_demo_prints_the_metrics_table_and_writes_replays_and_a_plot(tmp_path):
    out = tmp_path / "shown"
    r = runner.invoke(app, ["demo", "-n", "1", "--steps", "30", "-o", str(out),
                            "--task-seconds", "0.3"])
    assert r.exit_code == 0, r.output
    assert "falls [%]" in r.output and "vx RMSE" in r.output
    for name in ("wbc", "policy", "hybrid"):
        replay = out / f"replay_fan_{name}.html"
        assert str(replay) in r.output and "MeshCat.Viewer" in replay.read_text()
    assert (out / "tracking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"tracking plot: {out / 'tracking.png'}" in r.output
    r = runner.invoke(app, ["demo", "-n", "1", "--steps", "5", "--no-show", "-o",
                            str(tmp_path / "none")])
    assert r.exit_code == 0, r.output
    assert not (tmp_path / "none").exists() and "replay" not in r.output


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


def test_version_prints_the_package_version():
    from importlib.metadata import version

    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"wlm {version('wheel-legged-manipulation')}"


def test_options_mean_the_same_in_every_command():
    """-n/--episodes, -o/--out, --json and --seed wherever a command has them."""
    import re

    def options(*cmd):
        r = runner.invoke(app, [*cmd, "--help"], terminal_width=200)
        assert r.exit_code == 0, r.output
        return r.output

    for cmd in (["demo"], ["eval"], ["generate"], ["experiment"]):
        assert re.search(r"-n, --episodes", options(*cmd)), cmd
    for cmd in (["eval"], ["generate"], ["export"], ["experiment"], ["train"], ["teleop"]):
        assert re.search(r"-o, (--\S+, )*--out", options(*cmd)), cmd
    for cmd in (["demo"], ["eval"], ["generate"], ["bc"], ["train"], ["bench", "sim"],
                ["bench", "train"]):
        assert "--json" in options(*cmd), cmd
    for cmd in (["demo"], ["eval"], ["generate"], ["bc"], ["train"], ["teleop"]):
        assert "--seed" in options(*cmd), cmd


def test_eval_old_spellings_still_work_with_a_note(tmp_path):
    csv = tmp_path / "rows.csv"
    r = runner.invoke(app, ["eval", "--repetitions", "1", "--steps", "5", "--json", "--csv", str(csv)])
    assert r.exit_code == 0, r.output
    assert "--repetitions is deprecated" in r.output and "--csv is deprecated" in r.output
    assert json.loads(r.output.strip().splitlines()[-1])["episodes"] == 3 and csv.is_file()


def test_generate_json_summary(tmp_path):
    out = tmp_path / "e.h5"
    r = runner.invoke(app, ["generate", "-n", "1", "--steps", "3", "--workers", "1", "-o", str(out),
                            "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and summary["out"] == str(out) and out.is_file()


def test_every_controller_name_is_one_the_evaluation_builds():
    """The CLI's help, the evaluation's names and the WBC presets name the same controllers."""
    from wlm.experiments.evaluate import CONTROLLERS
    from wlm.wbc.config import PRESETS

    r = runner.invoke(app, ["eval", "--help"])
    assert r.exit_code == 0 and all(name in r.output for name in CONTROLLERS)
    assert {f"wbc_{p}" for p in PRESETS if p != "default"} == {c for c in CONTROLLERS
                                                             if c.startswith("wbc_")}
    r = runner.invoke(app, ["eval", "-c", "nope", "-n", "1"])
    assert r.exit_code == 2 and "unknown controller 'nope'; one of wbc," in r.output


def test_a_bare_ray_flag_means_a_local_ray():
    from wlm.experiments.cli_options import optional_ray_address
    from wlm.experiments.shards import LOCAL_RAY

    assert optional_ray_address(["eval", "--ray"]) == ["eval", "--ray", LOCAL_RAY]
    assert optional_ray_address(["eval", "--ray", "-n", "2"]) == ["eval", "--ray", LOCAL_RAY,
                                                                   "-n", "2"]
    assert optional_ray_address(["eval", "--ray", "10.0.0.1:6379"]) == ["eval", "--ray",
                                                                        "10.0.0.1:6379"]


def test_the_finetune_config_finds_its_clone_from_any_directory(tmp_path, monkeypatch):
    """finetune.yaml names its clone as a package path; run from elsewhere it is still found,
    and a given --init-from wins."""
    from wlm.experiments.experiment_paths import PACKAGE_ROOT
    from wlm.experiments.train_cli import build_config

    config = PACKAGE_ROOT / "learning/policies/finetune.yaml"
    assert build_config(config).run.init_from == "learning/policies/bc.pt"  # from the repo root
    monkeypatch.chdir(tmp_path)
    assert build_config(config).run.init_from == str(PACKAGE_ROOT / "learning/policies/bc.pt")
    mine = tmp_path / "mine.pt"
    assert build_config(config, init_from=mine).run.init_from == str(mine)


def test_train_threads_overrides_a_recipe_pinned_to_one_thread(tmp_path):
    from pathlib import Path

    from wlm.experiments.train_cli import build_config

    scratch = Path("learning/configs/scratch.yaml")
    pinned = build_config(scratch)
    assert pinned.env.n_threads == 1 and pinned.run.update_threads == 1
    every = build_config(scratch, threads=0)
    assert every.env.n_threads is None and every.run.update_threads == 0  # every core
    two = build_config(scratch, threads=2)
    assert two.env.n_threads == 2 and two.run.update_threads == 2
    assert two.ppo == pinned.ppo and two.env.n_envs == pinned.env.n_envs  # nothing else moves
    # a resumed run keeps its threads: torch's update rounds differently on more of them
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "config.json").write_text(json.dumps(pinned.to_dict()))
    r = runner.invoke(app, ["train", "--name", "x", "--runs-dir", str(tmp_path), "--resume",
                            "--threads", "2"])
    assert r.exit_code == 2 and "only --iterations may change, not env.n_threads" in r.output
    r = runner.invoke(app, ["train", "--name", "x", "--runs-dir", str(tmp_path), "--resume",
                            "--set", "ppo.learning_rate=3e-4"])
    assert r.exit_code == 2 and "not ppo.learning_rate" in r.output
    r = runner.invoke(app, ["train", "--name", "y", "--runs-dir", str(tmp_path),
                            "--set", "ppo.learnig_rate=3e-4", "--iterations", "0"])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and "unknown key(s) 'learnig_rate'" in lines[0]


def test_bc_takes_dotted_overrides(tmp_path):
    r = runner.invoke(app, ["bc", "--name", "b", "--runs-dir", str(tmp_path), "--set",
                            "dagger.rounds=0", "--set", "bc.batch_size=64", "--envs", "2",
                            "--expert-steps", "30", "--epochs", "1", "--json"])
    assert r.exit_code == 0, r.output
    saved = json.loads((tmp_path / "b" / "bc_config.json").read_text())
    assert saved["dagger"]["rounds"] == 0 and saved["bc"]["batch_size"] == 64
    assert saved["expert"]["n_envs"] == 2  # the flags apply after --set
    r = runner.invoke(app, ["bc", "--name", "c", "--runs-dir", str(tmp_path), "--set",
                            "dagger.roudns=0"])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and "roudns" in lines[0], r.output
