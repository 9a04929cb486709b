"""Expert-data generation: file contents, resume after an interruption, bad input."""

import json

import h5py
import numpy as np
import pytest

from wlm.experiments.generate import GenerateConfig, generate
from wlm.learning.dataset import DatasetError, finished_shards, read_demos, write_shard
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM, OBS_FIELDS, OBS_SLICES

CFG = GenerateConfig(episodes=4, steps=12, envs_per_shard=2, seed=5)


def _quiet(*_):
    pass


@pytest.fixture(scope="module")
def reference_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "expert.h5"
    generate(CFG, out, workers=1, echo=_quiet)
    return out


@pytest.fixture(scope="module")
def reference(reference_file):
    return read_demos(reference_file, expected_spec_hash=DEFAULT_SPEC.hash())


def test_every_key_reads_back(reference):
    demos, attrs = reference
    assert len(demos) == 4 and attrs["num_demos"] == 4
    for d in demos:
        T = len(d)
        assert d.obs.shape == (T, OBS_DIM) and d.actions.shape == (T, 12) and d.costs.shape == (T, 3)
        assert d.states.shape == (T, 41) and d.commands.shape == (T, 8) and d.dones[-1]
        assert np.isfinite(d.obs).all() and np.isfinite(d.actions).all()
        assert np.abs(d.actions[:, :6]).max() <= 35.0
        assert set(d.reward_terms) >= {"lin_vel_tracking", "gripper_pos_tracking"}
    assert "mujoco" in attrs["versions"] and attrs["spec_hash"] == DEFAULT_SPEC.hash()


def test_file_has_robomimic_layout(reference_file, reference):
    demos, _ = reference
    with h5py.File(reference_file, "r") as f:
        data = f["data"]
        assert isinstance(data.attrs["total"], np.integer)
        assert data.attrs["total"] == sum(len(d) for d in demos)
        env = json.loads(data.attrs["env_args"])
        assert env["env_name"] == "WheelLeggedLocoManip-v0" and env["type"] == 2
        assert env["env_kwargs"]["seed"] == CFG.seed
        for k, d in enumerate(demos):
            g = data[f"demo_{k}"]
            assert g.attrs["num_samples"] == len(d) and g["actions"].shape == (len(d), 12)
            for field in OBS_FIELDS:
                assert g[f"obs/{field.name}"].shape == (len(d), field.size)
                assert g[f"next_obs/{field.name}"].shape == (len(d), field.size)
            # the step's outcome is the next step's input (pushes change velocities only)
            for name in ("base_height", "leg_q", "arm_q"):
                np.testing.assert_allclose(g[f"next_obs/{name}"][:-1], g[f"obs/{name}"][1:],
                                           atol=1e-6)
        train = {n.decode() for n in f["mask/train"][()]}
        valid = {n.decode() for n in f["mask/valid"][()]}
        assert train | valid == set(data.keys()) and not train & valid and valid


def test_robomimic_sequence_dataset_indexes_the_file(reference_file, reference):
    pytest.importorskip("robomimic.utils.dataset", reason="robomimic is not installed")
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    keys = [f.name for f in OBS_FIELDS]
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": keys}})
    demos, attrs = reference
    n_train = sum(len(demos[int(n.split("_")[1])]) for n in attrs["mask/train"])
    for seq in (1, 10):
        ds = SequenceDataset(str(reference_file), obs_keys=keys,
                             dataset_keys=("actions", "rewards", "dones"), seq_length=seq,
                             filter_by_attribute="train", hdf5_cache_mode=None)
        assert len(ds) == n_train  # one sequence per step, padded at the ends
        item = ds[0]
        assert item["actions"].shape == (seq, 12)
        assert item["obs"]["base_lin_vel_body"].shape == (seq, 3)
        assert item["next_obs"]["arm_q"].shape == (seq, 6)
        first = demos[int(attrs["mask/train"][0].split("_")[1])]
        np.testing.assert_allclose(item["obs"]["leg_q"][0], first.obs[0, OBS_SLICES["leg_q"]],
                                   atol=1e-6)
        ds.close_and_delete_hdf5_handle()


def test_interrupted_run_resumes_without_loss_or_duplicates(tmp_path, reference, monkeypatch):
    import wlm.experiments.generate as gen

    out = tmp_path / "expert.h5"
    real = gen.rollout_shard
    calls = []

    def crash_on_second(cfg, shard):
        calls.append(shard)
        if len(calls) == 2:
            raise KeyboardInterrupt  # as if Ctrl-C arrived during the second shard
        return real(cfg, shard)

    monkeypatch.setattr(gen, "rollout_shard", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        generate(CFG, out, workers=1, echo=_quiet)
    assert finished_shards(out) == [0]
    monkeypatch.setattr(gen, "rollout_shard", real)
    generate(CFG, out, workers=1, echo=_quiet)
    demos, attrs = read_demos(out)
    ref, _ = reference
    assert attrs["num_demos"] == 4
    assert [len(d) for d in demos] == [len(d) for d in ref]
    for a, b in zip(ref, demos):  # same episodes, in order (BLAS kernels differ at ~1e-12)
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-6)
        np.testing.assert_allclose(a.states, b.states, atol=1e-6)


def test_resume_with_other_settings_is_refused(tmp_path):
    out = tmp_path / "expert.h5"
    from wlm.experiments.generate import _attrs

    write_shard(out, 0, 0, [], _attrs(CFG))
    other = GenerateConfig(episodes=4, steps=13, envs_per_shard=2, seed=5)
    with pytest.raises(DatasetError, match="different run"):
        generate(other, out, workers=1, echo=_quiet)


def test_bad_settings_and_unwritable_output(tmp_path):
    with pytest.raises(ValueError, match="episodes"):
        GenerateConfig(episodes=0)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(DatasetError, match="cannot write"):
        generate(GenerateConfig(episodes=1, steps=2, envs_per_shard=1), blocker / "sub" / "e.h5",
                 workers=1, echo=_quiet)


def test_generate_survives_kill_9_at_random_moments(tmp_path):
    """`wlm generate` killed with SIGKILL several times while it writes and rerun: the same
    episodes as an uninterrupted run, none lost or twice."""
    import signal
    import subprocess
    import sys
    import time

    cfg = GenerateConfig(episodes=12, steps=40, envs_per_shard=2, seed=3)
    ref = tmp_path / "ref.h5"
    generate(cfg, ref, workers=1, echo=_quiet)
    out = tmp_path / "killed" / "expert.h5"
    cmd = [sys.executable, "-c", "from wlm.experiments.cli import main; main()", "generate",
           "-o", str(out), "-n", str(cfg.episodes), "--steps", str(cfg.steps),
           "--envs-per-shard", str(cfg.envs_per_shard), "--seed", str(cfg.seed), "--workers", "1"]
    rng = np.random.default_rng(1)
    partial = []
    for _ in range(4):
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        while proc.poll() is None and "shard" not in (proc.stderr.read(64) or ""):
            pass  # until the progress bar shows: imports done, rollouts under way
        time.sleep(float(rng.uniform(0.0, 0.8)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
        done = finished_shards(out)
        partial.append(0 < len(done) < 6)
    assert any(partial), "no kill landed while shards were being written"
    final = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    want, _ = read_demos(ref)
    demos, attrs = read_demos(out)
    assert attrs["num_demos"] == len(want) == cfg.episodes
    for a, b in zip(want, demos):
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-6)
        np.testing.assert_allclose(a.states, b.states, atol=1e-6)
    assert not [p.name for p in out.parent.iterdir() if p.name.endswith(".tmp")]
