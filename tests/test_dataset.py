import h5py
import numpy as np
import pytest

from learning.dataset import (DatasetError, Demo, finished_shards, load_tensors, merge_shards,
                              read_demos, shard_attrs, write_shard)


def _demo(rng, T):
    return Demo(obs=rng.normal(size=(T, 46)), actions=rng.normal(size=(T, 12)),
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
    for a, b in zip(demos, back):
        np.testing.assert_allclose(a.obs, b.obs, rtol=1e-6)
        np.testing.assert_allclose(a.states, b.states, rtol=0)
        np.testing.assert_array_equal(a.dones, b.dones)
        np.testing.assert_allclose(a.reward_terms["lin_vel_tracking"],
                                   b.reward_terms["lin_vel_tracking"], rtol=1e-6)
    t = load_tensors(path, "abc")
    assert t["obs"].shape == (19, 46) and t["actions"].shape == (19, 12)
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
    with pytest.raises(Exception):
        write_shard(path, 0, 0, [bad], {"spec_hash": "abc"})
    assert finished_shards(path) == []
    assert not any(p.name.startswith("shard") for p in (tmp_path / "expert.h5.parts").iterdir())
