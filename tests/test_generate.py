"""Expert-data generation: file contents, resume after an interruption, bad input."""

import numpy as np
import pytest

from experiments.generate import GenerateConfig, generate
from learning.dataset import DatasetError, finished_shards, read_demos, write_shard
from robot_description import DEFAULT_SPEC

CFG = GenerateConfig(episodes=4, steps=12, envs_per_shard=2, seed=5)


def _quiet(*_):
    pass


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "expert.h5"
    generate(CFG, out, workers=1, echo=_quiet)
    return read_demos(out, expected_spec_hash=DEFAULT_SPEC.hash())


def test_every_key_reads_back(reference):
    demos, attrs = reference
    assert len(demos) == 4 and attrs["num_demos"] == 4
    for d in demos:
        T = len(d)
        assert d.obs.shape == (T, 46) and d.actions.shape == (T, 12) and d.costs.shape == (T, 3)
        assert d.states.shape == (T, 41) and d.commands.shape == (T, 8) and d.dones[-1]
        assert np.isfinite(d.obs).all() and np.isfinite(d.actions).all()
        assert np.abs(d.actions[:, :6]).max() <= 35.0
        assert set(d.reward_terms) >= {"lin_vel_tracking", "gripper_pos_tracking"}
    assert "mujoco" in attrs["versions"] and attrs["spec_hash"] == DEFAULT_SPEC.hash()


def test_interrupted_run_resumes_without_loss_or_duplicates(tmp_path, reference, monkeypatch):
    import experiments.generate as gen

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
    from experiments.generate import _attrs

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
