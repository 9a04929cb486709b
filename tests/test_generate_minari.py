"""`wlm generate --format minari`: a Minari dataset that minari loads, with the same episodes as
the robomimic file of the same seed, our env recoverable from it, atomic and resumable writing,
and bad input refused."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

minari = pytest.importorskip("minari", reason='the minari extra: pip install ".[minari]"')

from wlm.experiments.cli import app  # noqa: E402
from wlm.experiments.generate import GenerateConfig, MinariOutput, generate  # noqa: E402
from wlm.learning.dataset import finished_shards, read_demos, shard_dir  # noqa: E402
from wlm.learning.minari_dataset import DEFAULT_DATASET_ID, shard_base  # noqa: E402
from wlm.sim.layout import OBS_DIM  # noqa: E402

ARGS = ["-n", "3", "--steps", "12", "--envs-per-shard", "2", "--seed", "5", "--workers", "1"]
CFG = GenerateConfig(episodes=3, steps=12, envs_per_shard=2, seed=5)
ID = "test/wbc-tiny-v0"
runner = CliRunner()


def _quiet(*_):
    pass


def _error_line(r) -> str:
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.lower().startswith("error:")]
    assert len(lines) == 1, r.output
    return lines[0]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The same seed written by the CLI in both formats: (datasets root, robomimic file)."""
    root = tmp_path_factory.mktemp("minari")
    r = runner.invoke(app, ["generate", "--format", "minari", "--dataset-id", ID, "-o",
                            str(root), *ARGS])
    assert r.exit_code == 0, r.output
    h5 = root.parent / "expert.h5"
    r = runner.invoke(app, ["generate", "-o", str(h5), *ARGS])  # robomimic, the default
    assert r.exit_code == 0, r.output
    return root, h5


def test_loads_with_minari_and_holds_the_robomimic_files_episodes(made, monkeypatch):
    root, h5 = made
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    ds = minari.load_dataset(ID)
    by_path = minari.MinariDataset(root / ID / "data")
    assert list(minari.list_local_datasets()) == [ID]  # the shards' folder is gone, or hidden
    assert not shard_dir(shard_base(root, ID)).exists()
    demos, _ = read_demos(h5)
    env = ds.recover_environment()
    try:
        assert ds.observation_space == env.observation_space
        assert ds.action_space == env.action_space
        scaling = env.unwrapped.cfg.action
    finally:
        env.close()
    assert ds.total_episodes == by_path.total_episodes == len(demos) == 3
    assert ds.total_steps == sum(len(d) for d in demos)
    for ep, demo in zip(ds.iterate_episodes(), demos):
        T = len(demo)
        assert len(ep) == T and ep.observations.shape == (T + 1, OBS_DIM)
        np.testing.assert_array_equal(ep.observations[0], demo.obs[0])
        # the observations acted on, then the last outcome (a push between two steps changes
        # the velocities that the robomimic file's next_obs of the step before shows)
        np.testing.assert_array_equal(ep.observations[:T], demo.obs)
        np.testing.assert_array_equal(ep.observations[T], demo.next_obs[-1])
        np.testing.assert_array_equal(ep.rewards, demo.rewards)
        # the env's normalised action, which it turns back into the expert's physical one
        assert ds.action_space.contains(ep.actions[0])
        np.testing.assert_allclose(scaling.to_physical(ep.actions, demo.obs), demo.actions,
                                   atol=1e-5)
        assert ep.truncations[-1] and not ep.terminations.any()  # no fall in 12 steps
        np.testing.assert_array_equal(ep.infos["costs"][1:], demo.costs)
        assert set(ep.infos["reward_terms"]) == set(demo.reward_terms)
    meta = ds.storage.metadata
    assert json.loads(meta["generate_config"])["seed"] == 5 and meta["algorithm_name"] == "wbc"


def test_recover_environment_builds_our_env_in_a_fresh_process(made):
    """Nothing of ours imported first: the stored spec's entry point registers and builds it."""
    root, _ = made
    code = (
        "import minari, numpy as np\n"
        f"ds = minari.load_dataset({ID!r})\n"
        "env = ds.recover_environment()\n"
        "u = env.unwrapped\n"
        "print(type(u).__name__, u.cfg.seed, u.cfg.episode_length_s, u.cfg.vx_range)\n"
        "obs, _ = env.reset(seed=0)\n"
        "ep = ds[0]\n"
        "for a in ep.actions:\n"
        "    obs, r, term, trunc, info = env.step(a)\n"
        "print(len(ep.actions), bool(trunc), bool(np.isfinite(obs).all()), info['costs'].shape)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "MINARI_DATASETS_PATH": str(root)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["LocoManipSingleEnv 5 0.24 (-2.0, 2.0)",
                                          "12 True True (3,)"]


def test_a_killed_run_keeps_its_shards_writes_no_half_dataset_and_resumes(tmp_path, made,
                                                                          monkeypatch):
    import wlm.experiments.generate as gen
    import wlm.learning.minari_dataset as md

    target = MinariOutput(tmp_path, ID)
    real_shard, real_buffer = gen.rollout_shard, md.episode_buffer
    calls = []

    def crash_on_second_shard(cfg, shard):
        calls.append(shard)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_shard(cfg, shard)

    monkeypatch.setattr(gen, "rollout_shard", crash_on_second_shard)
    with pytest.raises(KeyboardInterrupt):
        generate(CFG, target, workers=1, echo=_quiet)
    shards = shard_base(tmp_path, ID)
    assert finished_shards(shards) == [0] and not (tmp_path / ID).exists()
    monkeypatch.setattr(gen, "rollout_shard", real_shard)

    def die_while_writing(*args, **kwargs):  # the dataset folder half built
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append("buffer")
        return real_buffer(*args, **kwargs)

    monkeypatch.setattr(md, "episode_buffer", die_while_writing)
    with pytest.raises(KeyboardInterrupt):
        generate(CFG, target, workers=1, echo=_quiet)
    assert finished_shards(shards) == [0, 1] and not (tmp_path / ID).exists()
    assert [p.name for p in (tmp_path / "test").iterdir() if p.name.endswith(".tmp")] == []
    monkeypatch.setattr(md, "episode_buffer", real_buffer)
    notes = []
    generate(CFG, target, workers=1, echo=notes.append)  # nothing to roll out: only the write
    assert not shard_dir(shards).exists()
    ours, ref = minari.MinariDataset(tmp_path / ID / "data"), minari.MinariDataset(
        made[0] / ID / "data")
    assert [len(e) for e in ours.iterate_episodes()] == [len(e) for e in ref.iterate_episodes()]
    for a, b in zip(ours.iterate_episodes(), ref.iterate_episodes()):
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)
    generate(CFG, target, workers=1, echo=notes.append)
    assert notes[-1].endswith("already complete for these settings")
    from wlm.learning.dataset import DatasetError

    with pytest.raises(DatasetError, match="other settings"):
        generate(GenerateConfig(episodes=3, steps=13, envs_per_shard=2, seed=5), target,
                 workers=1, echo=_quiet)
    (tmp_path / "test" / "stray-v0").mkdir()  # a folder that is no dataset: refused up front
    with pytest.raises(DatasetError, match="not a finished Minari dataset"):
        generate(CFG, MinariOutput(tmp_path, "test/stray-v0"), workers=1, echo=_quiet)
    assert not shard_dir(shard_base(tmp_path, "test/stray-v0")).exists()


def test_bad_format_dataset_id_and_unwritable_output_exit_2(tmp_path):
    line = _error_line(runner.invoke(app, ["generate", "--format", "parquet", *ARGS]))
    assert "--format" in line and "minari" in line
    line = _error_line(runner.invoke(app, ["generate", "--format", "minari", "--dataset-id",
                                           "no spaces allowed", "-o", str(tmp_path), *ARGS]))
    assert "--dataset-id" in line and "name-v<N>" in line
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        line = _error_line(runner.invoke(app, ["generate", "--format", "minari", "-o", str(out),
                                               *ARGS]))
        assert "--out" in line and "is a file" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # nothing was written
    import inspect

    import wlm.experiments.cli as cli

    default = inspect.signature(cli.generate).parameters["dataset_id"].default.default
    assert default == DEFAULT_DATASET_ID == MinariOutput(tmp_path).dataset_id


def test_without_out_the_dataset_goes_where_minari_looks(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    r = runner.invoke(app, ["generate", "--format", "minari", "-n", "1", "--steps", "3",
                            "--workers", "1"])
    assert r.exit_code == 0, r.output
    ds = minari.load_dataset(DEFAULT_DATASET_ID)
    assert ds.total_steps == 3 and (tmp_path / "datasets" / DEFAULT_DATASET_ID).is_dir()


def test_sigkill_mid_run_then_rerun_gives_the_same_dataset(tmp_path):
    """A real kill -9 while shards are written: no dataset folder appears, the rerun finishes
    it with the episodes of the uninterrupted run and leaves no temporary folder."""
    import signal
    import time

    cmd = [sys.executable, "-c", "from wlm.experiments.cli import main; main()", "generate",
           "--format", "minari", "--dataset-id", ID, "-o", str(tmp_path), "-n", "8", "--steps",
           "40", "--envs-per-shard", "1", "--seed", "5", "--workers", "1"]
    shards = shard_base(tmp_path, ID)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while proc.poll() is None and not finished_shards(shards) and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 0 < len(finished_shards(shards)) < 8, "the kill did not land mid-run"
    assert not (tmp_path / ID).exists()
    final = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    assert "resuming" in final.stdout
    ours = minari.MinariDataset(tmp_path / ID / "data")
    want = generate(GenerateConfig(episodes=8, steps=40, envs_per_shard=1, seed=5),
                    MinariOutput(tmp_path / "ref", ID), workers=1, echo=_quiet)
    ref = minari.MinariDataset(want["out"] + "/data")
    assert [len(e) for e in ours.iterate_episodes()] == [len(e) for e in ref.iterate_episodes()]
    for a, b in zip(ours.iterate_episodes(), ref.iterate_episodes()):
        np.testing.assert_allclose(a.observations, b.observations, atol=1e-6)
    assert not [p for p in (tmp_path / "test").iterdir() if p.name.startswith(".")]
