"""Expert datasets in HDF5 with a robomimic-style layout, written crash-safe, read as tensors.

Layout of a merged file::

    /data                      attrs: spec_hash, obs_fields, action_names, controller, seeds, versions...
    /data/demo_<k>/obs          [T, 46] float32   (sim.layout)
    /data/demo_<k>/actions      [T, 12] float32
    /data/demo_<k>/rewards      [T]     float32   (sum of the scaled reward terms)
    /data/demo_<k>/reward_terms/<name>  [T]
    /data/demo_<k>/costs        [T, 3]  float32   (arm limit, centroid distance, arm contact force)
    /data/demo_<k>/commands     [T, 8]  float32
    /data/demo_<k>/dones        [T]     bool      (a fall ends the demo early)
    /data/demo_<k>/states       [T, nq + nv] float64  MuJoCo qpos then qvel, before the step

While generating, every finished batch of demos is one shard file under `<path>.parts/`, written
to a temporary name and renamed, so an interrupted run loses at most the batch in flight and a
rerun resumes with the next shard. `merge_shards` builds the final file the same way.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

PER_STEP_KEYS = ("obs", "actions", "rewards", "costs", "commands", "dones", "states")


class DatasetError(RuntimeError):
    """A dataset that is missing, unreadable, incomplete or from another robot."""


@dataclass
class Demo:
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    commands: np.ndarray
    dones: np.ndarray
    states: np.ndarray
    reward_terms: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.actions)


def shard_dir(path: Path | str) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".parts")


def _shard_path(path: Path, index: int) -> Path:
    return shard_dir(path) / f"shard_{index:05d}.h5"


def finished_shards(path: Path | str) -> list[int]:
    d = shard_dir(path)
    if not d.is_dir():
        return []
    return sorted(int(p.stem.split("_")[1]) for p in d.glob("shard_*.h5"))


def _write_demo(group: h5py.Group, demo: Demo) -> None:
    group.create_dataset("obs", data=demo.obs.astype(np.float32))
    group.create_dataset("actions", data=demo.actions.astype(np.float32))
    group.create_dataset("rewards", data=demo.rewards.astype(np.float32))
    group.create_dataset("costs", data=demo.costs.astype(np.float32))
    group.create_dataset("commands", data=demo.commands.astype(np.float32))
    group.create_dataset("dones", data=demo.dones.astype(bool))
    group.create_dataset("states", data=demo.states.astype(np.float64))
    terms = group.create_group("reward_terms")
    for name, values in demo.reward_terms.items():
        terms.create_dataset(name, data=np.asarray(values, dtype=np.float32))
    group.attrs["num_samples"] = len(demo)


@contextmanager
def _atomic_h5(path: Path):
    """An h5py file at a temporary name, renamed into place only if the block succeeds."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(tmp, "w")
    except OSError as exc:
        raise DatasetError(f"cannot write {path}: {exc}") from exc
    try:
        yield f
    except BaseException:
        f.close()
        tmp.unlink(missing_ok=True)
        raise
    f.close()
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_attrs(group: h5py.Group, attrs: dict) -> None:
    for key, value in attrs.items():
        group.attrs[key] = value if isinstance(value, (int, float, str, np.ndarray)) else json.dumps(value)


def write_shard(path: Path | str, index: int, first_demo: int, demos: list[Demo], attrs: dict) -> Path:
    """Write one batch of demos (numbered from first_demo) as shard `index`, atomically."""
    target = _shard_path(Path(path), index)
    with _atomic_h5(target) as f:
        data = f.create_group("data")
        _write_attrs(data, attrs)
        for k, demo in enumerate(demos):
            _write_demo(data.create_group(f"demo_{first_demo + k}"), demo)
    return target


def shard_attrs(path: Path | str) -> dict | None:
    """Attributes of the first finished shard (to check a resume uses the same settings)."""
    shards = finished_shards(path)
    if not shards:
        return None
    with h5py.File(_shard_path(Path(path), shards[0]), "r") as f:
        return dict(f["data"].attrs)


def merge_shards(path: Path | str, remove_shards: bool = True) -> Path:
    """Combine every shard into the final file at `path` (atomic)."""
    path = Path(path)
    shards = finished_shards(path)
    if not shards:
        raise DatasetError(f"no finished shards under {shard_dir(path)} to merge")
    with _atomic_h5(path) as out:
        data = out.create_group("data")
        total = 0
        for i, index in enumerate(shards):
            with h5py.File(_shard_path(path, index), "r") as f:
                if i == 0:
                    for key, value in f["data"].attrs.items():
                        data.attrs[key] = value
                for name in f["data"]:
                    f.copy(f["data"][name], data, name=name)
                    total += int(f["data"][name].attrs["num_samples"])
        data.attrs["total"] = total
        data.attrs["num_demos"] = len(data.keys())
    if remove_shards:
        for index in shards:
            _shard_path(path, index).unlink()
        shard_dir(path).rmdir()
    return path


def _open(path: Path | str) -> h5py.File:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"dataset not found: {path} (make one with `wlm generate`)")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"cannot read dataset {path}: {exc} (corrupt? regenerate it)") from exc


def read_demos(path: Path | str, expected_spec_hash: str | None = None) -> tuple[list[Demo], dict]:
    """Every demo of a merged file and its attributes; checks keys and the robot spec."""
    with _open(path) as f:
        if "data" not in f:
            raise DatasetError(f"{path} has no /data group: not an expert dataset")
        attrs = dict(f["data"].attrs)
        if expected_spec_hash is not None and attrs.get("spec_hash") != expected_spec_hash:
            raise DatasetError(f"{path} was recorded for robot spec {attrs.get('spec_hash')!r}, "
                               f"this robot is {expected_spec_hash!r}: regenerate the data")
        demos = []
        names = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[1]))
        for name in names:
            g = f["data"][name]
            missing = [k for k in PER_STEP_KEYS if k not in g]
            if missing:
                raise DatasetError(f"{path}:/data/{name} lacks {missing}")
            terms = {k: g["reward_terms"][k][()] for k in g["reward_terms"]} if "reward_terms" in g else {}
            demos.append(Demo(**{k: g[k][()] for k in PER_STEP_KEYS}, reward_terms=terms))
    return demos, attrs


def load_tensors(path: Path | str, expected_spec_hash: str | None = None,
                 keys: tuple[str, ...] = ("obs", "actions")) -> dict:
    """Concatenated per-step arrays as torch tensors, plus `demo_index` [N] for splits."""
    import torch

    demos, attrs = read_demos(path, expected_spec_hash)
    if not demos:
        raise DatasetError(f"{path} holds no demos")
    out = {k: torch.from_numpy(np.concatenate([getattr(d, k) for d in demos])) for k in keys}
    out["demo_index"] = torch.from_numpy(np.concatenate([np.full(len(d), i) for i, d in enumerate(demos)]))
    out["attrs"] = attrs
    return out
