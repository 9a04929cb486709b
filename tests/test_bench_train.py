"""`wlm bench train`: the JSON carries the training rate, the raw replay rate, their ratio and the
split of an iteration."""

import json

from typer.testing import CliRunner

from wlm.experiments.cli import app

TINY = """
env: {n_envs: 4, n_threads: 1, episode_length_s: 0.3}
network: {actor_hidden: [16], critic_hidden: [16]}
ppo: {num_steps_per_env: 6, num_mini_batches: 2, num_learning_epochs: 1}
"""


def test_bench_train_json_has_its_fields(tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(TINY)
    out = CliRunner().invoke(app, ["bench", "train", "--config", str(cfg), "--repeats", "2",
                                   "--json"])
    assert out.exit_code == 0, out.output
    r = json.loads(out.output.strip().splitlines()[-1])
    assert r["n_envs"] == 4 and r["steps_per_env"] == 6 and r["repeats"] == 2
    for k in ("train_env_steps_per_s", "raw_env_steps_per_s", "ratio", "iteration_s"):
        assert r[k] > 0, k
    assert r["ratio_min"] <= r["ratio"] <= r["ratio_max"]
    assert set(r["split"]) == {"physics", "env_python", "inference", "update"}
    assert abs(sum(r["split"].values()) - 1.0) < 1e-6
    assert 0 < r["split"]["physics"] < 1
    assert r["init_from"] is None  # the config names no starting actor


def test_bench_train_starts_from_the_configs_actor(tmp_path, monkeypatch):
    """A finetune config is timed from the clone it names, not from random weights."""
    import wlm.learning.trainer

    loaded = []
    real = wlm.learning.trainer.init_actor_from

    def spy(model, path, *args, **kwargs):
        loaded.append(str(path))
        return real(model, path, *args, **kwargs)

    monkeypatch.setattr(wlm.learning.trainer, "init_actor_from", spy)
    cfg = tmp_path / "finetune.yaml"
    cfg.write_text(TINY.replace("network: {actor_hidden: [16], critic_hidden: [16]}",
                                "network: {actor_hidden: [256, 128, 64], critic_hidden: [16]}")
                   + "run: {init_from: learning/policies/bc.pt}\n")
    out = CliRunner().invoke(app, ["bench", "train", "--config", str(cfg), "--repeats", "1",
                                   "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.output.strip().splitlines()[-1])["init_from"] == "learning/policies/bc.pt"
    assert loaded == ["learning/policies/bc.pt"]  # the clone's weights, really loaded


def test_bench_train_bound_times_one_core(tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(TINY)
    out = CliRunner().invoke(app, ["bench", "train", "--config", str(cfg), "--repeats", "2",
                                   "--threads", "2", "--bound", "--json"])
    assert out.exit_code == 0, out.output
    r = json.loads(out.output.strip().splitlines()[-1])
    assert r["n_threads"] == 2 and r["single_core_iteration_s"] > 0
    assert r["ratio_bound"] > 0  # threads x raw replay / one-core iteration
    plain = CliRunner().invoke(app, ["bench", "train", "--config", str(cfg), "--repeats", "1",
                                     "--json"])
    assert json.loads(plain.output.strip().splitlines()[-1])["ratio_bound"] is None


def test_bench_train_names_a_missing_config(tmp_path):
    out = CliRunner().invoke(app, ["bench", "train", "--config", str(tmp_path / "no.yaml")])
    assert out.exit_code == 2 and "no config file" in out.output


def _bench_two_process_config(tmp_path, threads: int) -> dict:
    """`wlm bench train --json` of the tiny config in two processes (parallel.yaml)."""
    cfg = tmp_path / "parallel.yaml"
    cfg.write_text(TINY + "run: {processes: 2}\n")
    out = CliRunner().invoke(app, ["bench", "train", "--config", str(cfg), "--repeats", "1",
                                   "--threads", str(threads), "--json"])
    assert out.exit_code == 0, out.output
    return json.loads(out.output.strip().splitlines()[-1])


def test_bench_train_times_a_data_parallel_config_against_one_replay_of_all_worlds(
        tmp_path, monkeypatch):
    import wlm.learning.benchmark

    replayed = []
    real = wlm.learning.benchmark.replay_seconds

    def spy(world, start, controls):
        replayed.append((world.n_envs, world.n_threads, start.shape[0], controls.shape[:2]))
        return real(world, start, controls)

    monkeypatch.setattr(wlm.learning.benchmark, "replay_seconds", spy)
    r = _bench_two_process_config(tmp_path, threads=2)
    assert r["processes"] == 2 and r["n_envs"] == 4 and r["n_threads"] == 2
    assert r["ratio"] > 0 and abs(sum(r["split"].values()) - 1.0) < 1e-6
    # the raw side: one call over both processes' worlds, every step, on both threads
    assert replayed == [(4, 2, 4, (4, 6))] * 2  # the warm-up repeat and the timed one


def test_a_data_parallel_config_timed_on_one_core_runs_one_process(tmp_path):
    """No more processes than cores: two processes on one core would time two cores against
    a one-core replay."""
    r = _bench_two_process_config(tmp_path, threads=1)
    assert r["processes"] == 1 and r["n_threads"] == 1
    one = CliRunner().invoke(app, ["bench", "train", "--config", str(tmp_path / "parallel.yaml"),
                                   "--repeats", "1", "--threads", "2", "--processes", "1"])
    assert one.exit_code == 0, one.output
    assert "in 1 process(es)" in one.output and "2 threads" in one.output
