"""Expert datasets in Minari's format (Farama's offline-RL standard), built from the same shards
as the robomimic file (learning.dataset), written atomically.

A dataset is the folder `<root>/<dataset_id>` (root: `MINARI_DATASETS_PATH`, or `wlm generate -o`),
so `minari.load_dataset(dataset_id)` finds it when `MINARI_DATASETS_PATH=<root>`, and
`minari.MinariDataset(<root>/<dataset_id>/data)` reads it by path. Its env spec is the registered
`WheelLeggedLocoManip-v0` with the kwargs of the generation (EnvConfig fields), so
`dataset.recover_environment()` builds our one-world env (learning.single_env), and the
observation and action spaces are that env's. Per episode of T steps:

    observations  [T + 1, 48] float32  sim.layout order: the T the expert acted on, then the
                                       one after the end (a random push between two steps
                                       shows in the next one's velocities, as the expert saw it)
    actions       [T, 12]     float32  the env's normalised action (ActionScaling of the env
                                       kwargs, arm targets relative to the observed arm angles),
                                       clipped to its box, which changes nothing the robot does
                                       (torques beyond the motor limits are clipped by the env,
                                       arm targets beyond the joint ranges by MuJoCo)
    rewards, terminations (a fall), truncations (the episode length)  [T]
    infos/costs   [T + 1, 3]  the env's info["costs"] (row 0: the reset, zero)
    infos/reward_terms/<name>  [T + 1]  the env's info["reward/<name>"] (row 0 zero)

The physical actions, MuJoCo states and commands stay in the robomimic file of the same run.
The folder is built under a temporary name and renamed into place only when complete, so a
killed writer leaves no half dataset (its shards stay, and a rerun resumes from them).
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from .atomic_files import atomic_dir
from .dataset import Demo, DatasetError

DEFAULT_DATASET_ID = "wheel-legged/wbc-expert-v0"
NAMESPACE_METADATA = "namespace_metadata.json"  # minari.namespace's file name


def require_minari():
    try:
        import minari
    except ImportError as exc:
        raise DatasetError('the Minari format needs the minari package: pip install -c '
                           'constraints.txt ".[minari]"') from exc
    return minari


def default_root() -> Path:
    """Where minari itself looks: MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def check_dataset_id(dataset_id: str) -> str:
    """A dataset id minari accepts, `(namespace/)name-v<version>`, else a DatasetError."""
    require_minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except ValueError as exc:
        raise DatasetError(f"bad Minari dataset id {dataset_id!r}: give (namespace/)name-v<N>, "
                           f"e.g. {DEFAULT_DATASET_ID}") from exc
    return dataset_id


def dataset_path(root: Path | str, dataset_id: str) -> Path:
    return Path(root) / dataset_id


def shard_base(root: Path | str, dataset_id: str) -> Path:
    """The path whose `.parts` folder holds the shards while generating: hidden (minari lists
    no folder whose name starts with a dot) beside the dataset's folder."""
    path = dataset_path(root, dataset_id)
    return path.with_name(f".{path.name}")


def read_metadata(root: Path | str, dataset_id: str) -> dict | None:
    """The metadata of a finished dataset, None when there is none; a DatasetError for a
    folder in its place that is not one (found before any rollout, not at the end)."""
    meta = dataset_path(root, dataset_id) / "data" / "metadata.json"
    if not meta.is_file():
        if dataset_path(root, dataset_id).exists():
            raise DatasetError(f"{dataset_path(root, dataset_id)} exists but is not a finished "
                               "Minari dataset; delete it or choose another --dataset-id")
        return None
    try:
        return json.loads(meta.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"cannot read {meta} ({exc}); delete {meta.parent.parent} and "
                           "rerun") from exc


def env_spec(env_id: str, env_kwargs: dict):
    """The registered spec of `env_id` with the generation's kwargs: what minari stores and
    `recover_environment` makes."""
    import gymnasium as gym

    from . import env as _registers  # noqa: F401  (registers the id)

    return replace(gym.spec(env_id), kwargs=dict(env_kwargs))


def episode_buffer(demo: Demo, scaling, action_space, episode_id: int, steps: int):
    """One Demo as minari's EpisodeBuffer (layout in the module docstring)."""
    from minari.data_collector import EpisodeBuffer

    T = len(demo)
    obs = np.concatenate([demo.obs, demo.next_observations()[-1:]]).astype(np.float32)
    actions = np.clip(scaling.to_normalised(demo.actions.astype(np.float64), demo.obs),
                      action_space.low, action_space.high).astype(np.float32)
    fell = bool(demo.dones[-1]) and T < steps
    terminations = np.zeros(T, dtype=bool)
    truncations = np.zeros(T, dtype=bool)
    (terminations if fell else truncations)[-1] = True

    def with_reset_row(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32)
        return np.concatenate([np.zeros((1,) + x.shape[1:], np.float32), x])

    infos = {"costs": with_reset_row(demo.costs),
             "reward_terms": {k: with_reset_row(v) for k, v in demo.reward_terms.items()}}
    return EpisodeBuffer(id=episode_id, observations=obs, actions=actions,
                         rewards=demo.rewards.astype(np.float64), terminations=terminations,
                         truncations=truncations, infos=infos)


def _write_namespaces(root: Path, dataset_id: str) -> None:
    """The namespace files minari.create_namespace writes (so minari lists the namespace),
    for every level that has none."""
    parts = dataset_id.split("/")[:-1]
    for k in range(1, len(parts) + 1):
        folder = root.joinpath(*parts[:k])
        folder.mkdir(parents=True, exist_ok=True)
        if not (folder / NAMESPACE_METADATA).exists():
            (folder / NAMESPACE_METADATA).write_text("{}")


def write_dataset(root: Path | str, dataset_id: str, shards, env_id: str, env_kwargs: dict,
                  steps: int, metadata: dict) -> Path:
    """Build `<root>/<dataset_id>` from `shards` ((index, demos) in order, e.g.
    learning.dataset.read_shards), atomically; `metadata` adds our own keys (strings) to
    minari's. Refuses to replace a dataset that is there."""
    import gymnasium as gym

    minari = require_minari()
    from minari.dataset.minari_storage import MinariStorage

    root, target = Path(root), dataset_path(root, dataset_id)
    if target.exists():
        raise DatasetError(f"{target} already exists; delete it or choose another --dataset-id")
    spec = env_spec(env_id, env_kwargs)
    env = gym.make(spec)
    try:
        obs_space, act_space = env.observation_space, env.action_space
        scaling = env.unwrapped.cfg.action
    finally:
        env.close()
    try:
        _write_namespaces(root, dataset_id)
        with atomic_dir(target) as tmp:
            storage = MinariStorage.new(tmp / "data", observation_space=obs_space,
                                        action_space=act_space, env_spec=spec,
                                        data_format="hdf5")
            storage.update_metadata({"dataset_id": dataset_id,
                                     "minari_version": minari.__version__, **metadata})
            n = 0
            for _, demos in shards:
                storage.update_episodes([episode_buffer(d, scaling, act_space, n + k, steps)
                                         for k, d in enumerate(demos)])
                n += len(demos)
    except OSError as exc:
        raise DatasetError(f"cannot write {target}: {exc}") from exc
    return target
