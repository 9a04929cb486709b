"""Checkpoints of a learner (atomic, checked on load) and TorchScript export of the actor.

The ONNX export, with the action scaling and observation layout as metadata, is in
`learning.onnx_export`.

A checkpoint holds: format version, robot spec hash, obs/action/cost dims, the learner state
(networks incl. the observation normaliser, optimiser, iteration, learning rate), the curriculum
state, RNG states (torch CPU/CUDA global, numpy global, python `random`, and any named
generators passed in) and free-form `configs` / `extra` dicts. It is written to a temporary file
in the same folder, fsync'ed and renamed over the target, so a crash never leaves a torn file.
Loading uses `torch.load(weights_only=True)` (no arbitrary pickles) and refuses a checkpoint whose
spec hash or dims differ from the target's, naming both values.
"""

from __future__ import annotations

import copy
import json
import os
import pickle
import random
import warnings
import zipfile
from pathlib import Path
from typing import Any, Union

import numpy as np
import torch
from torch import nn

from wlm.robot_description import DEFAULT_SPEC

from .atomic_files import atomic_write
from .curriculum import RewardCurriculum
from .networks import ActorCritic
from .ppo import PPO

FORMAT_VERSION = 1
Generators = dict[str, Union[torch.Generator, np.random.Generator]]


class CheckpointMismatchError(ValueError):
    """The checkpoint was made for another robot spec or other obs/action/cost sizes."""


class CheckpointReadError(CheckpointMismatchError):
    """The file is not a readable checkpoint at all (empty, truncated, foreign); one line."""


def unreadable(path: Any, exc: BaseException) -> CheckpointReadError:
    """The one-line error for a file torch cannot read as a checkpoint. torch's own message
    goes on for lines about `weights_only=False`, which would run the file's pickled code: the
    advice a foreign file must not get."""
    if Path(path).is_file() and Path(path).stat().st_size == 0:
        why = "empty file"
    else:
        first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
        if "weights_only" in first or "Weights only load failed" in first:
            first = "holds objects other than tensors and plain data"
        why = f"{type(exc).__name__}: {first}"[:200] if first else type(exc).__name__
    return CheckpointReadError(f"{path}: not a readable checkpoint ({why}); give a file "
                               "written by `wlm bc` or `wlm train`")


def _np_legacy_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def _set_np_legacy_state(s: dict[str, Any]) -> None:
    np.random.set_state((s["name"], s["keys"].numpy().astype(np.uint32), s["pos"],
                         s["has_gauss"], s["cached"]))


def _py_random_state() -> dict[str, Any]:
    version, internal, gauss = random.getstate()
    return {"version": version, "internal": list(internal), "gauss": gauss}


def _rng_states(generators: Generators | None) -> dict[str, Any]:
    out: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": _np_legacy_state(),
                           "python": _py_random_state(), "generators": {}}
    if torch.cuda.is_available():
        out["torch_cuda"] = torch.cuda.get_rng_state_all()
    for name, g in (generators or {}).items():
        if isinstance(g, torch.Generator):
            out["generators"][name] = {"kind": "torch", "state": g.get_state()}
        else:
            out["generators"][name] = {"kind": "numpy", "state": g.bit_generator.state}
    return out


def _restore_rng(states: dict[str, Any], generators: Generators | None) -> None:
    torch.set_rng_state(states["torch"])
    if "torch_cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["torch_cuda"])
    _set_np_legacy_state(states["numpy"])
    p = states["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss"]))
    for name, g in (generators or {}).items():
        saved = states["generators"].get(name)
        if saved is None:
            raise KeyError(f"checkpoint has no RNG state for generator {name!r}; it has "
                           f"{sorted(states['generators'])}")
        if isinstance(g, torch.Generator):
            g.set_state(saved["state"])
        else:
            g.bit_generator.state = saved["state"]


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """torch.save, atomically (learning.atomic_files)."""
    return atomic_write(path, lambda f: torch.save(obj, f))


def save_checkpoint(path: str | os.PathLike, algorithm: PPO, *, spec_hash: str | None = None,
                    curriculum: RewardCurriculum | None = None,
                    generators: Generators | None = None,
                    configs: dict[str, Any] | None = None,
                    extra: dict[str, Any] | None = None,
                    env_state: dict[str, Any] | None = None,
                    rank_states: list[dict[str, Any]] | None = None) -> Path:
    """Write the learner's full training state to `path` atomically.

    spec_hash: the robot spec's `hash()` (default: `DEFAULT_SPEC`). generators: named torch or
    numpy generators whose states to keep (e.g. the env's command sampler). configs / extra:
    plain data (dicts of numbers, strings, lists) stored as-is. env_state: a snapshot of the
    episodes in flight (nested dicts and lists of numpy arrays, stored as tensors), so that a
    resumed run continues them instead of starting every world afresh. rank_states: in a
    data-parallel run (learning.data_parallel), what each further rank (1, 2, ...) draws and has
    in flight, as `rank_state` made it there; this process's own is rank 0's.
    """
    m = algorithm.model
    blob = {
        "format_version": FORMAT_VERSION,
        "spec_hash": spec_hash if spec_hash is not None else DEFAULT_SPEC.hash(),
        "obs_dim": m.obs_dim, "action_dim": m.action_dim, "num_cost_heads": m.num_costs,
        "algorithm": algorithm.state_dict(),
        "curriculum": curriculum.state_dict() if curriculum is not None else None,
        "rng": _rng_states(generators),
        "configs": configs or {}, "extra": extra or {},
        "env_state": _as_tensors(env_state),
        "ranks": [{"rng": r["rng"], "env_state": _as_tensors(r["env_state"])}
                  for r in rank_states or []],
    }
    return atomic_torch_save(blob, path)


# what only continuing the same run needs: the optimizer's moments and the actor the finetune is
# anchored to (the clone, shipped beside it); a shipped policy drops them (a third of the size)
RESUME_ONLY = ("optimizer", "anchor_actor")


def save_shipped(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy a training checkpoint as a policy to ship: the networks (actor, critics,
    normaliser), curricula and configs, without `RESUME_ONLY`. It evaluates, exports, serves as
    the hybrid's primary and critic and starts a finetune (`run.init_from`) as the full file does;
    it cannot resume its run."""
    blob = read_checkpoint(src)
    blob["algorithm"] = {k: v for k, v in blob["algorithm"].items() if k not in RESUME_ONLY}
    return atomic_torch_save(blob, dst)


def rank_state(generators: Generators | None, env_state: dict[str, Any] | None
               ) -> dict[str, Any]:
    """One data-parallel rank's share of a checkpoint: its RNG states (global and the named
    generators) and its episodes in flight; `save_checkpoint(rank_states=...)` stores it."""
    return {"rng": _rng_states(generators), "env_state": env_state}


def _as_tensors(x: Any) -> Any:
    """numpy arrays -> tensors inside nested dicts/lists (weights-only loading takes tensors)."""
    if isinstance(x, dict):
        return {k: _as_tensors(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_as_tensors(v) for v in x]
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x).copy())
    if isinstance(x, np.generic):
        return x.item()
    return x


def as_arrays(x: Any) -> Any:
    """The inverse of the env-state storing: tensors -> numpy arrays inside nested dicts/lists."""
    if isinstance(x, dict):
        return {k: as_arrays(v) for k, v in x.items()}
    if isinstance(x, list):
        return [as_arrays(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.numpy().copy()
    return x


def _is_torchscript(path: str | os.PathLike) -> bool:
    try:
        with zipfile.ZipFile(path) as z:
            return any("/code/" in n or n.startswith("code/") for n in z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def read_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu"
                    ) -> dict[str, Any]:
    """The raw checkpoint dict (safe, weights-only unpickling)."""
    if _is_torchscript(path):
        raise CheckpointReadError(f"{path}: a TorchScript policy (an export), not a checkpoint; "
                                  "give the .pt that `wlm bc` or `wlm train` wrote")
    try:
        with warnings.catch_warnings():  # torch's notes on odd files: the error says it all
            warnings.simplefilter("ignore")
            blob = torch.load(Path(path), map_location=map_location, weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError, KeyError,
            AttributeError, IndexError, TypeError, UnicodeDecodeError) as exc:
        if isinstance(exc, (FileNotFoundError, IsADirectoryError, PermissionError)):
            raise CheckpointReadError(f"{path}: cannot read ({exc.strerror})") from exc
        raise unreadable(path, exc) from exc
    if not isinstance(blob, dict):
        raise CheckpointReadError(f"{path}: not a checkpoint (holds a {type(blob).__name__}, "
                                  "not the dict `wlm bc` and `wlm train` write)")
    if blob.get("format_version") != FORMAT_VERSION:
        raise CheckpointMismatchError(
            f"{path}: checkpoint format {blob.get('format_version')!r}, this code reads "
            f"{FORMAT_VERSION}")
    return blob


def checkpoint_problems(blob: dict[str, Any], spec_hash: str | None = None,
                        where: str = "model", **sizes: int) -> list[str]:
    """What keeps a checkpoint from fitting here: a robot spec other than `spec_hash` (default:
    `DEFAULT_SPEC`'s) and every size in `sizes` (e.g. obs_dim=48) that differs; `where` names
    the sizes' source in the messages."""
    want = spec_hash if spec_hash is not None else DEFAULT_SPEC.hash()
    problems = []
    if blob["spec_hash"] != want:
        problems.append(f"robot spec hash {blob['spec_hash']} (checkpoint) != {want} (now)")
    for key, now in sizes.items():
        if blob[key] != now:
            problems.append(f"{key} {blob[key]} (checkpoint) != {now} ({where})")
    return problems


def _check(blob: dict[str, Any], model: ActorCritic, spec_hash: str | None, path: Any) -> None:
    problems = checkpoint_problems(blob, spec_hash, obs_dim=model.obs_dim,
                                   action_dim=model.action_dim, num_cost_heads=model.num_costs)
    if problems:
        raise CheckpointMismatchError(f"{path}: cannot load: " + "; ".join(problems))


def load_checkpoint(path: str | os.PathLike, algorithm: PPO, *, spec_hash: str | None = None,
                    curriculum: RewardCurriculum | None = None,
                    generators: Generators | None = None, restore_rng: bool = True,
                    load_optimizer: bool = True, rank: int = 0) -> dict[str, Any]:
    """Restore a learner (and curriculum, RNGs) saved by `save_checkpoint`.

    rank: which data-parallel rank's generators and episodes to restore (the learner is the same
    on every rank). Raises CheckpointMismatchError before touching anything if the spec hash or
    dims differ, or the checkpoint holds no such rank.
    Returns {"iteration", "configs", "extra", "env_state"} (env_state None if none was saved).
    """
    blob = read_checkpoint(path)  # CPU: RNG states must stay CPU tensors; weights copy over
    _check(blob, algorithm.model, spec_hash, path)
    if rank:
        others = blob.get("ranks") or []
        if rank > len(others):
            raise CheckpointMismatchError(
                f"{path}: holds {len(others) + 1} data-parallel rank(s), asked for rank {rank}")
        blob["rng"], blob["env_state"] = others[rank - 1]["rng"], others[rank - 1]["env_state"]
    algorithm.load_state_dict(blob["algorithm"], load_optimizer=load_optimizer)
    if curriculum is not None:
        if blob["curriculum"] is None:
            raise CheckpointMismatchError(f"{path}: checkpoint holds no curriculum state")
        curriculum.load_state_dict(blob["curriculum"])
    if restore_rng:
        _restore_rng(blob["rng"], generators)
    return {"iteration": algorithm.iteration, "configs": blob["configs"], "extra": blob["extra"],
            "env_state": as_arrays(blob.get("env_state"))}


def load_model(path: str | os.PathLike, model: ActorCritic, *,
               spec_hash: str | None = None) -> ActorCritic:
    """Load only the networks (for evaluation or export); same checks as `load_checkpoint`."""
    blob = read_checkpoint(path)
    _check(blob, model, spec_hash, path)
    model.load_state_dict(blob["algorithm"]["model"])
    return model


class DeployedPolicy(nn.Module):
    """Deterministic actor with the observation normaliser inside: raw obs (B, D) -> action (B, A).

    The normaliser's statistics are frozen into buffers (mean, std, clip), so the exported
    module needs no training code and gives exactly `ActorCritic.act_inference`.
    """

    def __init__(self, model: ActorCritic):
        super().__init__()
        norm = model.normalizer
        self.register_buffer("obs_mean", norm.mean.detach().clone())
        self.register_buffer("obs_std", norm.std.detach().clone())
        self.normalize: bool = bool(norm.enabled)
        self.clip: float = float(norm.clip) if norm.clip is not None else float("inf")
        self.net = copy.deepcopy(model.actor.mean_net)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        if self.normalize:
            x = ((obs - self.obs_mean) / self.obs_std).clamp(-self.clip, self.clip)
        return self.net(x)


def export_policy(model: ActorCritic, path: str | os.PathLike,
                  spec_hash: str | None = None, meta_extra: dict[str, Any] | None = None) -> Path:
    """TorchScript the deterministic actor (normaliser folded in) to `path`.

    The file carries `meta.json` (obs/action dims, spec hash) as an extra file; load with
    `torch.jit.load(path)` and call it on raw observations. `meta_extra` (plain data, e.g. the
    action scaling that maps the output to physical units) is merged into meta.json.
    """
    meta = {"obs_dim": model.obs_dim, "action_dim": model.action_dim,
            "spec_hash": spec_hash if spec_hash is not None else DEFAULT_SPEC.hash(),
            **(meta_extra or {})}
    return save_torchscript(DeployedPolicy(model), path, meta)


def save_torchscript(policy: nn.Module, path: str | os.PathLike, meta: dict[str, Any]) -> Path:
    """TorchScript `policy` (raw obs -> normalised action) to `path` with `meta` as meta.json.

    A module that is already TorchScript is saved as it is; written atomically
    (learning.atomic_files), so a failed save leaves no torn file.
    """
    policy = policy.cpu().eval()
    with warnings.catch_warnings():  # torch.jit is deprecated in favour of torch.export
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = policy if isinstance(policy, torch.jit.ScriptModule) else torch.jit.script(policy)
    extra = {"meta.json": json.dumps(meta)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return atomic_write(path, lambda f: torch.jit.save(scripted, f, _extra_files=extra))
