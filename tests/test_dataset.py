import h5py
import numpy as np
import pytest

from wlm.learning.dataset import (DatasetError, Demo, finished_shards, load_tensors, merge_shards,
                                  read_demos, shard_attrs, split_demos, write_shard)
from wlm.sim.layout import OBS_DIM


def _demo(rng, T):
    return Demo(obs=rng.normal(size=(T, OBS_DIM)), actions=rng.normal(size=(T, 12)),
                rewards=rng.normal(size=T), costs=rng.random((T, 3)), commands=rng.normal(size=(T, 8)),
                dones=np.r_[np.zeros(T - 1, bool), True], states=rng.normal(size=(T, 41)),
                reward_terms={"lin_vel_tracking": rng.random(T)})


def test_shards_merge_and_read_back_every_key(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "expert.h5"
    demos = [_demo(rng, T) for T in (5, 7, 3, 4)]
    attrs = {"spec_hash": "abc", "seeds": [1, 2]}
    write_shard(path, 0, 0, demos[:2], attrs)
    write_shard(path, 1, 2, demos[2:], attrs)
    assert finished_shards(path) == [0, 1]
    assert shard_attrs(path)["spec_hash"] == "abc"
    merge_shards(path)
    back, back_attrs = read_demos(path, expected_spec_hash="abc")
    assert back_attrs["total"] == 19 and back_attrs["num_demos"] == 4
    assert isinstance(back_attrs["total"], np.integer)
    for a, b in zip(demos, back):
        np.testing.assert_allclose(a.obs, b.obs, rtol=1e-6)
        np.testing.assert_allclose(a.states, b.states, rtol=0)
        np.testing.assert_array_equal(a.dones, b.dones)
        np.testing.assert_allclose(a.reward_terms["lin_vel_tracking"],
                                   b.reward_terms["lin_vel_tracking"], rtol=1e-6)
    t = load_tensors(path, "abc")
    assert t["obs"].shape == (19, OBS_DIM) and t["actions"].shape == (19, 12)
    assert t["demo_index"].max().item() == 3


def test_dataset_errors(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "expert.h5"
    with pytest.raises(DatasetError, match="not found"):
        read_demos(path)
    write_shard(path, 0, 0, [_demo(rng, 3)], {"spec_hash": "abc"})
    merge_shards(path)
    with pytest.raises(DatasetError, match="robot spec"):
        read_demos(path, expected_spec_hash="other")
    with h5py.File(path, "a") as f:
        del f["data/demo_0/actions"]
    with pytest.raises(DatasetError, match="actions"):
        read_demos(path)
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(b"not an hdf5 file")
    with pytest.raises(DatasetError, match="cannot read"):
        read_demos(corrupt)
    with pytest.raises(DatasetError, match="no finished shards"):
        merge_shards(tmp_path / "empty.h5")


def test_failed_shard_write_leaves_nothing(tmp_path):
    path = tmp_path / "expert.h5"
    bad = _demo(np.random.default_rng(2), 3)
    bad.reward_terms = {"x": object()}  # not storable: the write fails midway
    with pytest.raises((TypeError, ValueError)):
        write_shard(path, 0, 0, [bad], {"spec_hash": "abc"})
    assert finished_shards(path) == []
    assert not any(p.name.startswith("shard") for p in (tmp_path / "expert.h5.parts").iterdir())


def test_masks_split_whole_demos_with_a_seed(tmp_path):
    rng = np.random.default_rng(3)
    path = tmp_path / "expert.h5"
    write_shard(path, 0, 0, [_demo(rng, 3) for _ in range(10)], {"spec_hash": "abc"})
    merge_shards(path, remove_shards=False, valid_fraction=0.2, split_seed=7)
    _, attrs = read_demos(path)
    assert len(attrs["mask/valid"]) == 2 and len(attrs["mask/train"]) == 8
    assert sorted(attrs["mask/train"] + attrs["mask/valid"], key=lambda n: int(n[5:])) == \
        [f"demo_{k}" for k in range(10)]
    merge_shards(path, remove_shards=False, valid_fraction=0.2, split_seed=7)
    assert read_demos(path)[1]["mask/valid"] == attrs["mask/valid"]  # same seed, same split
    with h5py.File(path, "r") as f:
        assert f["mask/train"].dtype.kind == "S"  # bytes, as robomimic decodes them
    assert split_demos(["demo_0"], 0.1, 0) == (["demo_0"], [])


def test_first_flat_layout_still_reads(tmp_path):
    rng = np.random.default_rng(4)
    demo = _demo(rng, 5)
    path = tmp_path / "old.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("data/demo_0")
        for key in ("obs", "actions", "rewards", "costs", "commands", "dones", "states"):
            g.create_dataset(key, data=getattr(demo, key))
        g.attrs["num_samples"] = 5
        f["data"].attrs["total"] = "5"
    back, attrs = read_demos(path)
    np.testing.assert_allclose(back[0].obs, demo.obs)
    assert "layout_version" not in attrs
    assert load_tensors(path)["obs"].shape == (5, OBS_DIM)


def test_missing_observation_key_is_named(tmp_path):
    path = tmp_path / "expert.h5"
    write_shard(path, 0, 0, [_demo(np.random.default_rng(5), 3)], {"spec_hash": "abc"})
    merge_shards(path)
    with h5py.File(path, "a") as f:
        del f["data/demo_0/obs/leg_q"]
    with pytest.raises(DatasetError, match="obs/leg_q"):
        read_demos(path)
