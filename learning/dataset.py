"""Expert datasets in robomimic's HDF5 layout, written crash-safe, read as arrays or tensors.

Layout of a merged file (robomimic's documented layout, plus our own fields)::

    /data                       attrs: total (int, transitions), num_demos, env_args (JSON:
                                env_name, type, env_kwargs), spec_hash, obs_fields,
                                action_names, controller, versions, layout_version...
    /data/demo_<k>              attrs: num_samples (T)
        obs/<field>             [T, size] float32  one dataset per sim.layout observation field
        next_obs/<field>        [T, size] float32  the observation after the step
        actions                 [T, 12] float32    physical: 6 torques [Nm], 6 arm targets [rad]
        rewards                 [T]     float32    sum of the scaled reward terms
        dones                   [T]     bool       true on the last step (a fall ends it early)
        states                  [T, nq + nv] float64  MuJoCo qpos then qvel, before the step
        costs                   [T, 3]  float32    arm limit, centroid distance, arm contact force
        commands                [T, 8]  float32    sim.layout command vector
        reward_terms/<name>     [T]     float32
    /mask/train, /mask/valid    demo names as bytes: a seeded split of whole demos

Files of the first layout (one flat `obs` [T, OBS_DIM] per demo, no `next_obs`) still read here; for
robomimic regenerate them.

While generating, every finished batch of demos is one shard file under `<path>.parts/`, written
to a temporary name and renamed, so an interrupted run loses at most the batch in flight and a
rerun resumes with the next shard. `merge_shards` builds the final file the same way.
"""

from __future__ import annotations

import json
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

from wlm.sim.layout import OBS_DIM, OBS_FIELDS

from .atomic_files import atomic_path

LAYOUT_VERSION = 2  # 1: flat obs per demo; 2: robomimic's per-key obs/next_obs and masks
ARRAY_KEYS = ("actions", "rewards", "costs", "commands", "dones", "states")
PER_STEP_KEYS = ("obs", *ARRAY_KEYS)
ROBOMIMIC_GYM_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE


class DatasetError(RuntimeError):
    """A dataset that is missing, unreadable, incomplete or from another robot."""


@dataclass
class Demo:
    """One episode. obs/next_obs are flat [T, OBS_DIM] in sim.layout order; without next_obs the next
    row of obs stands in (the last row repeats), which suits synthetic data only."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    commands: np.ndarray
    dones: np.ndarray
    states: np.ndarray
    reward_terms: dict[str, np.ndarray]
    next_obs: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.actions)

    def next_observations(self) -> np.ndarray:
        if self.next_obs is not None:
            return self.next_obs
        return np.concatenate([self.obs[1:], self.obs[-1:]]) if len(self.obs) else self.obs


def env_args(env_name: str, env_kwargs: dict) -> str:
    """robomimic's `env_args` attribute: the env to rebuild, as JSON."""
    return json.dumps({"env_name": env_name, "type": ROBOMIMIC_GYM_TYPE, "env_kwargs": env_kwargs})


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


def _write_obs(group: h5py.Group, flat: np.ndarray) -> None:
    flat = np.asarray(flat, dtype=np.float32).reshape(len(flat), OBS_DIM)
    start = 0
    for f in OBS_FIELDS:
        group.create_dataset(f.name, data=flat[:, start:start + f.size])
        start += f.size


def _write_demo(group: h5py.Group, demo: Demo, action_dtype=np.float32) -> None:
    _write_obs(group.create_group("obs"), demo.obs)
    _write_obs(group.create_group("next_obs"), demo.next_observations())
    group.create_dataset("actions", data=demo.actions.astype(action_dtype))
    group.create_dataset("rewards", data=demo.rewards.astype(np.float32))
    group.create_dataset("costs", data=demo.costs.astype(np.float32))
    group.create_dataset("commands", data=demo.commands.astype(np.float32))
    group.create_dataset("dones", data=demo.dones.astype(bool))
    group.create_dataset("states", data=demo.states.astype(np.float64))
    terms = group.create_group("reward_terms")
    for name, values in demo.reward_terms.items():
        terms.create_dataset(name, data=np.asarray(values, dtype=np.float32))
    group.attrs["num_samples"] = np.int64(len(demo))


@contextmanager
def _atomic_h5(path: Path):
    """An h5py file at a temporary name, renamed into place only if the block succeeds."""
    with ExitStack() as stack:
        try:
            tmp = stack.enter_context(atomic_path(path))
            f = stack.enter_context(h5py.File(tmp, "w"))
        except OSError as exc:
            raise DatasetError(f"cannot write {path}: {exc}") from exc
        yield f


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


def write_demo_file(path: Path | str, demos: list[Demo], attrs: dict, action_dtype=np.float32,
                    extra: Callable[[h5py.Group, int], None] | None = None) -> Path:
    """A finished file of `demos` at `path`, atomically: the merged layout (attrs, every demo in
    mask/train), `extra(group, k)` adding fields to demo k's group. Recorded sessions
    (learning.recording) keep their actions in float64 so that they replay bit for bit."""
    path = Path(path)
    with _atomic_h5(path) as f:
        data = f.create_group("data")
        _write_attrs(data, attrs)
        names = []
        for k, demo in enumerate(demos):
            names.append(f"demo_{k}")
            group = data.create_group(names[-1])
            _write_demo(group, demo, action_dtype)
            if extra is not None:
                extra(group, k)
        data.attrs["total"] = np.int64(sum(len(d) for d in demos))
        data.attrs["num_demos"] = np.int64(len(demos))
        data.attrs["layout_version"] = np.int64(LAYOUT_VERSION)
        f.create_dataset("mask/train", data=np.array([n.encode() for n in names], dtype="S16"))
        f.create_dataset("mask/valid", data=np.array([], dtype="S16"))
    return path


def read_shards(path: Path | str):
    """(index, demos) of every finished shard in order, one shard in memory at a time: what the
    writers of other formats (learning.minari_dataset) build their file from."""
    for index in finished_shards(path):
        demos, _ = read_demos(_shard_path(Path(path), index))
        yield index, demos


def delete_shards(path: Path | str) -> None:
    """Delete the finished shards and their folder (once the final file is in place)."""
    for index in finished_shards(path):
        _shard_path(Path(path), index).unlink()
    shard_dir(path).rmdir()


def shard_attrs(path: Path | str) -> dict | None:
    """Attributes of the first finished shard (to check a resume uses the same settings); every
    finished shard is opened, so that a truncated one stops the resume before any work."""
    attrs = None
    for index in finished_shards(path):
        shard = _shard_path(Path(path), index)
        try:
            with h5py.File(shard, "r") as f:
                if attrs is None:
                    attrs = dict(f["data"].attrs)
        except (OSError, KeyError) as exc:
            raise DatasetError(f"shard {shard} is unreadable ({type(exc).__name__}: truncated?); "
                               "delete it and rerun to regenerate it") from None
    return attrs


def split_demos(names: list[str], valid_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """(train, valid) demo names: a seeded draw of whole demos, at least one of each when there
    are two or more demos and the fraction is positive."""
    if not 0.0 <= valid_fraction < 1.0:
        raise ValueError(f"valid_fraction must be in [0, 1), got {valid_fraction}")
    n_valid = int(round(valid_fraction * len(names)))
    if valid_fraction > 0 and len(names) > 1:
        n_valid = min(max(n_valid, 1), len(names) - 1)
    chosen = set(np.random.default_rng(seed).choice(len(names), size=n_valid, replace=False).tolist())
    return ([n for i, n in enumerate(names) if i not in chosen],
            [n for i, n in enumerate(names) if i in chosen])


def _demo_names(data: h5py.Group) -> list[str]:
    return sorted(data.keys(), key=lambda n: int(n.split("_")[1]))


def merge_shards(path: Path | str, remove_shards: bool = True, valid_fraction: float = 0.1,
                 split_seed: int = 0) -> Path:
    """Combine every shard into the final file at `path` (atomic), with the train/valid masks."""
    path = Path(path)
    shards = finished_shards(path)
    if not shards:
        raise DatasetError(f"no finished shards under {shard_dir(path)} to merge")
    with _atomic_h5(path) as out:
        data = out.create_group("data")
        total = 0
        for i, index in enumerate(shards):
            try:
                f = h5py.File(_shard_path(path, index), "r")
            except OSError as exc:
                raise DatasetError(f"shard {_shard_path(path, index)} is unreadable ({exc}); "
                                   "delete it and rerun to regenerate it") from exc
            with f:
                if i == 0:
                    for key, value in f["data"].attrs.items():
                        data.attrs[key] = value
                for name in f["data"]:
                    f.copy(f["data"][name], data, name=name)
                    total += int(f["data"][name].attrs["num_samples"])
        names = _demo_names(data)
        data.attrs["total"] = np.int64(total)
        data.attrs["num_demos"] = np.int64(len(names))
        data.attrs["layout_version"] = np.int64(LAYOUT_VERSION)
        train, valid = split_demos(names, valid_fraction, split_seed)
        data.attrs["mask_seed"] = np.int64(split_seed)
        for key, subset in (("train", train), ("valid", valid)):
            out.create_dataset(f"mask/{key}", data=np.array([n.encode() for n in subset], dtype="S16"))
    if remove_shards:
        delete_shards(path)
    return path


def _open(path: Path | str) -> h5py.File:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"dataset not found: {path} (make one with `wlm generate`)")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"cannot read dataset {path}: {exc} (corrupt? regenerate it)") from exc


def _read_obs(g: h5py.Group, key: str, names: list[str], where: str) -> np.ndarray:
    missing = [f"{key}/{n}" for n in names if n not in g[key]]
    if missing:
        raise DatasetError(f"{where} lacks {missing}")
    return np.concatenate([g[key][n][()] for n in names], axis=1)


def _read_demo(g: h5py.Group, where: str, obs_names: list[str]) -> Demo:
    missing = [k for k in PER_STEP_KEYS if k not in g]
    if missing:
        raise DatasetError(f"{where} lacks {missing}")
    arrays = {k: g[k][()] for k in ARRAY_KEYS}
    terms = {k: g["reward_terms"][k][()] for k in g["reward_terms"]} if "reward_terms" in g else {}
    if isinstance(g["obs"], h5py.Dataset):  # the first, flat layout
        return Demo(obs=g["obs"][()], **arrays, reward_terms=terms)
    next_obs = _read_obs(g, "next_obs", obs_names, where) if "next_obs" in g else None
    return Demo(obs=_read_obs(g, "obs", obs_names, where), **arrays, reward_terms=terms,
                next_obs=next_obs)


def read_demos(path: Path | str, expected_spec_hash: str | None = None) -> tuple[list[Demo], dict]:
    """Every demo of a merged file (either layout) and its attributes; checks keys and the robot
    spec. Observations come back flat, in the order of the file's `obs_fields`."""
    with _open(path) as f:
        if "data" not in f:
            raise DatasetError(f"{path} has no /data group: not an expert dataset")
        attrs = dict(f["data"].attrs)
        if expected_spec_hash is not None and attrs.get("spec_hash") != expected_spec_hash:
            raise DatasetError(f"{path} was recorded for robot spec {attrs.get('spec_hash')!r}, "
                               f"this robot is {expected_spec_hash!r}: regenerate the data")
        obs_names = json.loads(attrs["obs_fields"]) if "obs_fields" in attrs else [
            fld.name for fld in OBS_FIELDS]
        demos = [_read_demo(f["data"][name], f"{path}:/data/{name}", obs_names)
                 for name in _demo_names(f["data"])]
        for key in ("train", "valid"):
            if f"mask/{key}" in f:
                attrs[f"mask/{key}"] = [n.decode() for n in f[f"mask/{key}"][()]]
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
