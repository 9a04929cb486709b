"""Seeded shards of embarrassingly parallel work, run in local processes or on a Ray cluster.

A job (expert generation, an evaluation, one cell of an experiment, a task's episodes) is split
into shards, each a pure function of its config and its shard index. The driver writes each
shard's result atomically as it arrives (`ShardStore`), so an interrupted run resumes with the
missing shards only, and the merged result does not depend on where, or in which order, the
shards ran: the local path and a Ray cluster give the same figures for the same seeds.

Results travel back to the driver (not written by the workers), so a cluster needs no shared
filesystem; the workers need the project installed (`./bootstrap.sh` on each node) and, on a
remote cluster, get the driver's checkout's code through Ray's working_dir (a driver running an
installed package sends none: the nodes run their own install).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import json
import multiprocessing as mp
import os
import signal
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wlm import SOURCE_TREE
from wlm.learning.atomic_files import atomic_write_bytes, atomic_write_text

LOCAL_RAY = "local"  # `--ray` with no address: a Ray started on this machine's cores
RAY_HINT = "install the cluster extra: pip install -e '.[cluster]' (or ./bootstrap.sh)"
# what a remote cluster's workers do not need of this checkout
RAY_EXCLUDES = [".git", ".venv", "runs", "data", "experiments/results", "**/__pycache__"]


def shard_seed(seed: int, shard: int) -> int:
    """The seed of shard k of a run seeded `seed`: shard 0 keeps the run's seed (a one-shard run
    is the unsharded run); the others draw independent streams, none equal to another run's."""
    if shard == 0:
        return seed
    return int(np.random.SeedSequence([seed, shard]).generate_state(1, np.uint32)[0])


def split(total: int, per_shard: int) -> list[int]:
    """Sizes of the shards of `total` items, `per_shard` each (the last one smaller)."""
    if total < 1 or per_shard < 1:
        raise ValueError(f"need total >= 1 and per_shard >= 1, got {total} and {per_shard}")
    return [min(per_shard, total - start) for start in range(0, total, per_shard)]


class ShardStoreError(RuntimeError):
    pass


# shard files hold plain data only: a folder copied from elsewhere must not run code on load
# (as unpickling would); the dataclasses they may hold are this project's own
OWN_PACKAGE = "wlm"
# the subpackages' names before they moved under wlm, as shard files of that time name them
OLD_PACKAGES = ("sim", "experiments", "learning", "wbc", "hybrid", "robot_description")


def _encode(x: Any, arrays: dict[str, np.ndarray]) -> Any:
    """`x` as JSON-able data, its arrays moved into `arrays` (tagged dicts say what came from
    what, so that `_decode` restores the same types)."""
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, (int, float)) and type(x) in (int, float):
        return x
    if isinstance(x, np.ndarray):
        if x.dtype.hasobject:
            raise TypeError("a shard result holds an object array, which only pickle stores")
        key = f"a{len(arrays)}"
        arrays[key] = x
        return {"__array__": key}
    if isinstance(x, np.generic):
        return {"__scalar__": x.dtype.str, "value": x.item()}
    if isinstance(x, (list, tuple)):
        items = [_encode(v, arrays) for v in x]
        return items if isinstance(x, list) else {"__tuple__": items}
    if isinstance(x, dict):
        return {"__dict__": [[_encode(k, arrays), _encode(v, arrays)] for k, v in x.items()]}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        cls = type(x)
        if cls.__module__.split(".")[0] != OWN_PACKAGE:
            raise TypeError(f"a shard result holds a {cls.__module__}.{cls.__qualname__}")
        return {"__dataclass__": f"{cls.__module__}:{cls.__qualname__}",
                "fields": {f.name: _encode(getattr(x, f.name), arrays)
                           for f in dataclasses.fields(x)}}
    if isinstance(x, Path):
        return {"__path__": str(x)}
    raise TypeError(f"a shard result holds a {type(x).__name__}, which shard files do not store")


def _dataclass(name: str) -> type:
    module, _, qualname = name.partition(":")
    if module.split(".")[0] in OLD_PACKAGES:  # an interrupted run of before resumes
        module = f"{OWN_PACKAGE}.{module}"
    if module.split(".")[0] != OWN_PACKAGE:
        raise ValueError(f"names a class outside this project ({name})")
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    if not (isinstance(obj, type) and dataclasses.is_dataclass(obj)):
        raise ValueError(f"names {name}, not a dataclass")
    return obj


def _decode(x: Any, arrays) -> Any:
    if isinstance(x, list):
        return [_decode(v, arrays) for v in x]
    if not isinstance(x, dict):
        return x
    if "__array__" in x:
        return arrays[x["__array__"]]
    if "__scalar__" in x:
        return np.dtype(x["__scalar__"]).type(x["value"])
    if "__tuple__" in x:
        return tuple(_decode(v, arrays) for v in x["__tuple__"])
    if "__dict__" in x:
        return {_decode(k, arrays): _decode(v, arrays) for k, v in x["__dict__"]}
    if "__path__" in x:
        return Path(x["__path__"])
    if "__dataclass__" in x:
        cls = _dataclass(x["__dataclass__"])
        obj = object.__new__(cls)  # the saved fields as they were: no __init__ checks again
        for f in dataclasses.fields(cls):
            if f.name in x["fields"]:
                object.__setattr__(obj, f.name, _decode(x["fields"][f.name], arrays))
        return obj
    raise ValueError(f"unknown entry {sorted(x)[:3]}")


def dump_result(result: Any) -> bytes:
    """A shard result as an .npz file's bytes: its arrays, and the rest as JSON."""
    arrays: dict[str, np.ndarray] = {}
    tree = json.dumps(_encode(result, arrays)).encode()
    buf = io.BytesIO()
    np.savez(buf, __tree__=np.frombuffer(tree, dtype=np.uint8), **arrays)
    return buf.getvalue()


def load_result(path: Path) -> Any:
    """The shard result in `path` (no pickle: object arrays are refused)."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    tree = json.loads(arrays.pop("__tree__").tobytes().decode())
    return _decode(tree, arrays)


class ShardStore:
    """A folder of finished shards of one job: `<k>.npz` each (plain data, see `dump_result`),
    written atomically, and the job's config; a folder holding another config's shards, or
    shards that cannot be read, is refused rather than mixed."""

    SUFFIX = ".npz"

    def __init__(self, folder: Path, config: dict):
        self.folder = Path(folder)
        self.config = json.loads(json.dumps(config, sort_keys=True, default=str))
        if self.folder.exists() and not self.folder.is_dir():
            raise ShardStoreError(f"{self.folder} is a file, not a folder of shards; delete it")
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = self.folder / "job.json"
        if meta.exists():
            try:
                previous = json.loads(meta.read_text())
            except (ValueError, UnicodeDecodeError):
                previous = None
            if not isinstance(previous, dict):
                raise ShardStoreError(f"{meta} is truncated or corrupt; delete {self.folder} to "
                                      "start over")
            if previous != self.config:
                changed = sorted(k for k in set(previous) | set(self.config)
                                 if previous.get(k) != self.config.get(k))
                raise ShardStoreError(f"{self.folder} holds shards of another job ({', '.join(changed)} "
                                      "differ); rerun with the same settings to resume, or delete it")
        else:
            atomic_write_text(meta, json.dumps(self.config, sort_keys=True))
        if any(self.folder.glob("[0-9]*.pkl")):
            raise ShardStoreError(f"{self.folder} holds pickled shards of an older version, which "
                                  "are not read (they could run code); delete it to start over")

    def path(self, shard: int) -> Path:
        return self.folder / f"{shard:05d}{self.SUFFIX}"

    def done(self) -> set[int]:
        return {int(p.stem) for p in self.folder.glob(f"[0-9]*{self.SUFFIX}") if p.stem.isdigit()}

    def write(self, shard: int, result: Any) -> None:
        atomic_write_bytes(self.path(shard), dump_result(result))

    def read(self, shard: int) -> Any:
        path = self.path(shard)
        try:
            return load_result(path)
        except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError,
                ImportError, zipfile.BadZipFile) as exc:
            raise ShardStoreError(f"{path} is truncated or corrupt ({type(exc).__name__}); delete "
                                  "it and rerun to redo that shard") from None


@contextlib.contextmanager
def open_store(parts: Path | None, config: dict) -> Iterator[ShardStore]:
    """The job's ShardStore in `parts` (kept: a rerun resumes there), or in a temporary folder
    removed afterwards when there is none."""
    if parts is not None:
        yield ShardStore(parts, config)
        return
    with tempfile.TemporaryDirectory(prefix="wlm-shards-") as tmp:
        yield ShardStore(Path(tmp), config)


@dataclass(frozen=True)
class Backend:
    """Where shards run: `workers` local processes (None: every core; 1: in this process), or a
    Ray cluster at `ray` ("local": one started here with `workers` CPUs; else an address such as
    "127.0.0.1:6379" or "ray://head:10001")."""

    workers: int | None = None
    ray: str | None = None

    @property
    def name(self) -> str:
        return f"ray ({self.ray})" if self.ray else f"{self.n_local()} local process(es)"

    def n_local(self) -> int:
        return max(1, self.workers or os.cpu_count() or 1)

    def map(self, fn: Callable, jobs: list[tuple[int, tuple]]) -> Iterator[tuple[int, Any]]:
        """Yields (shard, fn(*args)) for jobs [(shard, args)] as they finish."""
        if not jobs:
            return iter(())
        if self.ray:
            return _ray_map(fn, jobs, self)
        if min(self.n_local(), len(jobs)) == 1:
            return ((k, fn(*args)) for k, args in jobs)
        return _pool_map(fn, jobs, min(self.n_local(), len(jobs)))


def _call(fn, shard, args):
    return shard, fn(*args)


def _star_call(item):
    return _call(*item)


def _init_worker():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _pool_map(fn, jobs, workers):
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_star_call, [(fn, k, args) for k, args in jobs])


def ray_init(backend: Backend):
    """Connect to (or start) the backend's Ray; returns (the ray module, whether this call
    started or joined it: then the caller shuts it down)."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(f"--ray needs Ray: {RAY_HINT}") from exc
    if ray.is_initialized():
        return ray, False
    env = {"env_vars": {"OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}}
    kwargs: dict = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    # the workers import the driver's checkout, whichever is installed; an installed package
    # (no source tree) sends no code: the workers import their own install
    if backend.ray == LOCAL_RAY:
        if SOURCE_TREE is not None:
            path = [str(SOURCE_TREE), *filter(None, [os.environ.get("PYTHONPATH")])]
            env["env_vars"]["PYTHONPATH"] = os.pathsep.join(path)
        # address "local": a new Ray of our own, even where another one runs on this machine
        ray.init(address="local", num_cpus=backend.n_local(), runtime_env=env, **kwargs)
    else:
        if SOURCE_TREE is not None:
            env["working_dir"] = str(SOURCE_TREE)
            env["excludes"] = RAY_EXCLUDES
        try:
            ray.init(address=backend.ray, runtime_env=env, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise RuntimeError(f"cannot reach the Ray cluster at {backend.ray!r}: {exc}; start one "
                               "with `ray start --head` or pass --ray with no address for a "
                               "local one") from exc
    return ray, True


def _ray_map(fn, jobs, backend):
    ray, owned = ray_init(backend)
    remote = ray.remote(num_cpus=1, max_retries=2)(_call)
    pending = {remote.remote(fn, k, args): k for k, args in jobs}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                pending.pop(ref)
                yield ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if owned:
            ray.shutdown()


def run_shards(fn: Callable, jobs: list[tuple[int, tuple]], store: ShardStore, backend: Backend,
               progress: bool = True, desc: str = "shards") -> list[Any]:
    """Every job's result in shard order: the finished ones read from `store`, the others run on
    `backend` and stored as they arrive (an interrupted run keeps every finished shard)."""
    from tqdm import tqdm

    wanted = {k for k, _ in jobs}
    # the finished shards read first: a corrupt one stops the run before any work
    results = {k: store.read(k) for k in sorted(store.done() & wanted)}
    todo = [(k, args) for k, args in jobs if k not in results]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=desc, unit="shard",
               disable=not progress)
    try:
        for k, result in backend.map(fn, todo):
            store.write(k, result)
            results[k] = store.read(k)  # as a resumed run will see it
            bar.update(1)
    finally:
        bar.close()
    return [results[k] for k, _ in jobs]
