"""`wlm generate`: WBC expert rollouts over randomised commands, recorded as an HDF5 dataset in
robomimic's layout (`learning.dataset`) or as a Minari dataset (`learning.minari_dataset`).

Episodes run in batches ("shards") of `envs_per_shard` worlds; local processes or a Ray cluster
take shards (experiments.shards), so every core works. Shard k uses seed `seed * 1_000_003 + k`,
so a rerun of the same command rebuilds exactly the shards that are missing (an interrupted run
resumes with nothing lost or duplicated) and the dataset does not depend on the number of
workers. Both formats share the episode source, the shard files and the resume; only the last
step differs: the robomimic writer merges the shards into one file, the Minari writer builds its
dataset folder from them.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wlm.learning.dataset import (LAYOUT_VERSION, Demo, DatasetError, delete_shards, env_args,
                                  finished_shards, merge_shards, read_shards, shard_attrs,
                                  shard_dir, write_shard)
from wlm.learning.minari_dataset import DEFAULT_DATASET_ID
from wlm.learning.reward_tracker import RewardTracker
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim import SimConfig, make_world
from wlm.sim.config import CONTROL_DT
from wlm.sim.falls import FallCriteria
from wlm.sim.layout import ACTION_NAMES, OBS_FIELDS, PAPER_VX_RANGE, PAPER_WZ_RANGE
from wlm.sim.disturbances import push_base
from wlm.sim.protocol import ProtocolConfig
from wlm.sim.rollout import CommandSchedule, Rollout, control_steps, sample_velocity_commands

from .run_folder import package_versions
from .shards import Backend


@dataclass(frozen=True)
class GenerateConfig:
    episodes: int = 64
    steps: int = 250  # control steps per episode (5 s at 50 Hz)
    envs_per_shard: int = 16
    seed: int = 0
    vx_range: tuple[float, float] = PAPER_VX_RANGE  # [m/s]
    wz_range: tuple[float, float] = PAPER_WZ_RANGE  # [rad/s]
    command_period_s: float = 2.5  # [s] velocity commands are redrawn this often
    retarget_period_s: float = 2.0  # [s] a fresh gripper target this often (random walk between)
    push_probability: float = 0.01  # per step: a random push widens the states the data covers
    push_velocity: float = 0.3  # [m/s] largest push
    valid_fraction: float = 0.1  # whole demos in the file's mask/valid (drawn with `seed`)

    def __post_init__(self):
        for name in ("episodes", "steps", "envs_per_shard"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.valid_fraction < 1.0:
            raise ValueError(f"valid_fraction must be in [0, 1), got {self.valid_fraction}")

    @property
    def n_shards(self) -> int:
        return -(-self.episodes // self.envs_per_shard)


FORMATS = ("robomimic", "minari")


@dataclass(frozen=True)
class MinariOutput:
    """Where a Minari dataset goes: the folder `<root>/<dataset_id>`; root is what minari reads
    as MINARI_DATASETS_PATH."""

    root: Path
    dataset_id: str = DEFAULT_DATASET_ID


def env_kwargs(cfg: GenerateConfig) -> dict:
    """The EnvConfig fields of the env the data belongs to (both formats record them): the
    command ranges, the seed and the episode length."""
    return {"seed": cfg.seed, "vx_range": list(cfg.vx_range), "wz_range": list(cfg.wz_range),
            "episode_length_s": cfg.steps * CONTROL_DT}


def _attrs(cfg: GenerateConfig) -> dict:
    from wlm.learning.env import ENV_ID
    from wlm.wbc import WbcConfig

    # actions are physical (torques, arm targets), not the env's normalised ones: see action_units
    return {"spec_hash": DEFAULT_SPEC.hash(), "generate_config": json.dumps(asdict(cfg)),
            "env_args": env_args(ENV_ID, env_kwargs(cfg)),
            "action_units": "6 joint torques [Nm] then 6 arm joint position targets [rad]",
            "controller": "wbc", "controller_config": json.dumps(WbcConfig().to_dict(), default=str),
            "obs_fields": json.dumps([f.name for f in OBS_FIELDS]),
            "action_names": json.dumps(list(ACTION_NAMES)),
            "versions": json.dumps(package_versions())}


def rollout_shard(cfg: GenerateConfig, shard: int) -> list[Demo]:
    """The demos of one shard: envs_per_shard WBC episodes (fewer in the last shard)."""
    from wlm.wbc.batched import BatchedWbc

    n = min(cfg.envs_per_shard, cfg.episodes - shard * cfg.envs_per_shard)
    seed = cfg.seed * 1_000_003 + shard
    rng = np.random.default_rng(seed)
    with make_world(SimConfig(n_envs=n, n_threads=1, seed=seed)) as world:
        box = ProtocolConfig()
        schedule = CommandSchedule(
            box.targets(n, rng), control_steps(cfg.retarget_period_s, world.control_dt),
            velocities=lambda ids: sample_velocity_commands(rng, len(ids), cfg.vx_range,
                                                            cfg.wz_range),
            velocity_steps=control_steps(cfg.command_period_s, world.control_dt))
        roll = Rollout(world, schedule, FallCriteria())
        roll.start()
        tracker = RewardTracker(n, world.control_dt)
        tracker.reset(world, np.arange(n))
        expert = BatchedWbc(n)
        expert.reset(np.arange(n), world.state())
        rec = {k: [] for k in ("obs", "next_obs", "actions", "rewards", "costs", "commands",
                               "states")}
        terms_rec: dict[str, list] = {}
        length = np.full(n, cfg.steps)
        for t in range(cfg.steps):
            cmd, _ = roll.advance_commands()
            pushed = np.flatnonzero(rng.random(n) < cfg.push_probability)
            if pushed.size:  # a random push widens the states the data covers
                angle = rng.uniform(-np.pi, np.pi, pushed.size)
                speed = rng.uniform(0, cfg.push_velocity, pushed.size)  # [m/s]
                push_base(world, speed * world.total_mass, angle, pushed)
            obs, state = world.observe(), world.state()
            action = expert.act(obs, state, cmd)
            step = roll.step(action)
            reward, terms, costs = tracker.step(world, step.obs)
            for key, value in (("obs", obs), ("next_obs", np.array(step.obs)), ("actions", action),
                               ("rewards", reward), ("costs", costs), ("commands", cmd),
                               ("states", np.concatenate([state.qpos, state.qvel], axis=1))):
                rec[key].append(value)
            for name, value in terms.items():
                terms_rec.setdefault(name, []).append(value)
            length[step.fell] = t + 1
            if roll.fallen.all():
                break
    arrays = {k: np.stack(v) for k, v in rec.items()}
    term_arrays = {k: np.stack(v) for k, v in terms_rec.items()}
    demos = []
    for i in range(n):
        T = int(length[i])
        dones = np.zeros(T, dtype=bool)
        dones[-1] = True
        demos.append(Demo(**{k: v[:T, i] for k, v in arrays.items()}, dones=dones,
                          reward_terms={k: v[:T, i] for k, v in term_arrays.items()}))
    return demos


class _RobomimicWriter:
    """One HDF5 file at `out`, its shards under `out.parts`."""

    def __init__(self, out: Path):
        self.out = self.shards = Path(out)

    def existing(self) -> dict | None:
        if not self.out.exists():
            return None
        from wlm.learning.dataset import read_demos

        _, attrs = read_demos(self.out)
        if attrs.get("layout_version") != LAYOUT_VERSION:
            raise DatasetError(f"{self.out} is in the old flat layout, which robomimic cannot "
                               "read; delete it and rerun to regenerate it")
        return attrs

    def finish(self, cfg: GenerateConfig) -> None:
        merge_shards(self.out, valid_fraction=cfg.valid_fraction, split_seed=cfg.seed)


class _MinariWriter:
    """The folder `<root>/<dataset_id>`, its shards in a hidden folder beside it."""

    def __init__(self, target: MinariOutput):
        from wlm.learning import minari_dataset as md

        self.md, self.target = md, target
        md.check_dataset_id(target.dataset_id)
        self.out = md.dataset_path(target.root, target.dataset_id)
        self.shards = md.shard_base(target.root, target.dataset_id)

    def existing(self) -> dict | None:
        return self.md.read_metadata(self.target.root, self.target.dataset_id)

    def finish(self, cfg: GenerateConfig) -> None:
        from wlm.learning.env import ENV_ID

        attrs = _attrs(cfg)
        meta = {k: attrs[k] for k in ("spec_hash", "generate_config", "controller",
                                      "controller_config", "obs_fields", "action_names",
                                      "versions")}
        meta.update(algorithm_name="wbc", action_units=(
            "the env's normalised action (its ActionScaling: torques [Nm] / torque_scale, arm "
            "targets [rad] relative to the observed arm angles / arm_scale)"),
            description=(
            "Whole-body-controller expert rollouts of the arm-equipped wheel-legged robot over "
            "randomised velocity commands and gripper targets (a random walk with jumps), with "
            "random pushes; infos carry the env's constraint costs and reward terms."))
        self.md.write_dataset(self.target.root, self.target.dataset_id,
                              read_shards(self.shards), ENV_ID, env_kwargs(cfg), cfg.steps, meta)
        delete_shards(self.shards)


def generate(cfg: GenerateConfig, out: Path | MinariOutput, workers: int | None = None,
             echo=print, backend: Backend | None = None) -> dict:
    """Run (or resume) the generation and write the dataset: a robomimic HDF5 file at `out`
    (a path) or a Minari dataset (a MinariOutput). Shards run on `backend` (default: `workers`
    local processes); each is written as it arrives."""
    writer = _MinariWriter(out) if isinstance(out, MinariOutput) else _RobomimicWriter(out)
    fmt = "minari" if isinstance(out, MinariOutput) else "robomimic"
    out = writer.out
    attrs = _attrs(cfg)
    existing = writer.existing()
    if existing is not None:
        if existing.get("generate_config") != attrs["generate_config"]:
            other = "--dataset-id or --out" if fmt == "minari" else "--out"
            raise DatasetError(f"{out} already exists with other settings; choose another "
                               f"{other} or delete it")
        if finished_shards(writer.shards):  # killed after the dataset was in place
            delete_shards(writer.shards)
        echo(f"{out} is already complete for these settings")
        return {"out": str(out), "format": fmt, "episodes": cfg.episodes, "new_transitions": 0}
    previous = shard_attrs(writer.shards)
    if previous is not None:
        for key in ("spec_hash", "generate_config"):
            if previous.get(key) != attrs[key]:
                raise DatasetError(
                    f"{out} has shards from a different run ({key} differs); rerun with the same "
                    f"settings to resume, or delete {shard_dir(writer.shards)} to start over")
    done = set(finished_shards(writer.shards))
    todo = [k for k in range(cfg.n_shards) if k not in done]
    if done:
        echo(f"resuming: {len(done)} of {cfg.n_shards} shards already done")
    backend = backend or Backend(workers=workers)
    t0, transitions, falls = time.perf_counter(), 0, 0
    bar = tqdm(total=len(todo), desc="shards", unit="shard")
    try:
        for shard, demos in backend.map(rollout_shard, [(k, (cfg, k)) for k in todo]):
            write_shard(writer.shards, shard, shard * cfg.envs_per_shard, demos, attrs)
            transitions += sum(len(d) for d in demos)
            falls += sum(bool(d.dones[-1] and len(d) < cfg.steps) for d in demos)
            bar.update(1)
    except KeyboardInterrupt:
        bar.close()
        echo(f"interrupted: {len(finished_shards(writer.shards))} of {cfg.n_shards} shards are "
             "safe on disk; rerun the same command to resume")
        raise
    bar.close()
    elapsed = time.perf_counter() - t0
    writer.finish(cfg)
    summary = {"out": str(out), "format": fmt, "episodes": cfg.episodes,
               "new_transitions": transitions, "expert_falls": falls, "seconds": elapsed,
               "transitions_per_s": transitions / elapsed if elapsed > 0 else float("nan"),
               "backend": backend.name}
    echo(f"wrote {out}: {transitions} new transitions in {elapsed:.1f} s "
         f"({summary['transitions_per_s']:.0f} transitions/s on {backend.name}), "
         f"expert falls: {falls}")
    return summary
