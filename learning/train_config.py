"""The configuration of a training run (`wlm train`, learning.trainer): the run's own settings and
the sections of the env, network, PPO and P3O, loaded strictly from YAML and dotted overrides."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from .config import (ConfigError, FromDict, from_dict, jsonable, require_non_negative,
                     require_positive, to_dict)
from .env import EnvConfig
from .networks import NetworkConfig, default_network
from .p3o import P3OConfig
from .ppo import PPOConfig

ALGOS = ("acppo", "ppo")


@dataclass(frozen=True)
class RunConfig:
    """Run-level settings.

    algo: "acppo" (reward critic + constraint critic + P3O penalty) or "ppo" (no constraint
        critic, no penalty; costs are still logged).
    init_from: a behaviour-cloning (or any) checkpoint whose actor and normaliser start the run.
    init_std: the actor std after `init_from`, in normalised action units (x 10 Nm for the six
        torques, rad for the six arm targets); a float or 12 values. None keeps the checkpoint's.
    checkpoint_every: iterations between checkpoints (episodes run on across them).
    torch_threads: torch's intra-op threads. 1 by default: the networks are small and MuJoCo's
        rollout threads hold the cores while torch waits; with 2 torch threads on this 2-core
        machine one iteration of 64 worlds ran 3-15x slower (measured: 4.5k vs 0.2-2.4k
        env-steps/s). None leaves torch's setting alone.
    update_threads: torch's intra-op threads during the update, when the physics threads are
        idle (0: every core; None: as torch_threads).
    processes: data-parallel processes (learning.data_parallel): each steps env.n_envs /
        processes worlds and runs its own share of the collect and the update, the gradients
        averaged between them. The thread counts above and env.n_threads are per process (0 or
        None: the machine's cores shared among the processes). On 2 cores, 2 processes of one
        thread each run an iteration of the shipped finetune in 2.7-3.0 s against 3.2-3.8 s for
        one process of two threads (docs/design.md).
    """

    algo: str = "acppo"
    iterations: int = 100
    seed: int = 0
    checkpoint_every: int = 10
    keep_checkpoints: int = 3
    init_from: str | None = None
    init_std: float | tuple[float, ...] | None = 0.05
    torch_threads: int | None = 1
    update_threads: int | None = 0
    processes: int = 1

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(f"run.algo must be one of {ALGOS}, got {self.algo!r}")
        if self.iterations < 0 or self.checkpoint_every < 1 or self.keep_checkpoints < 1:
            raise ConfigError("need run.iterations >= 0, checkpoint_every >= 1, "
                              "keep_checkpoints >= 1")
        require_non_negative(self, "seed")
        require_positive(self, "init_std", "torch_threads", "processes")
        require_non_negative(self, "update_threads")


@dataclass(frozen=True)
class TrainConfig(FromDict):
    run: RunConfig = field(default_factory=RunConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    network: NetworkConfig = field(default_factory=default_network)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    p3o: P3OConfig = field(default_factory=P3OConfig)

    def __post_init__(self) -> None:
        if self.env.n_envs % self.run.processes:
            raise ConfigError(f"env.n_envs {self.env.n_envs} does not split evenly over "
                              f"run.processes {self.run.processes}: make it a multiple")

    def to_dict(self) -> dict[str, Any]:
        return jsonable(to_dict(self))

    def replace(self, **sections: dict[str, Any]) -> TrainConfig:
        """A copy with fields of the named sections replaced, e.g. replace(run={"seed": 1})."""
        merged = {}
        for name, changes in sections.items():
            if not changes:
                continue
            current = getattr(self, name)
            unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(current)})
            if unknown:
                raise ConfigError(f"{name}: unknown key(s) {unknown}")
            merged[name] = from_dict(type(current), {**_shallow(current), **changes})
        return dataclasses.replace(self, **merged)  # checked as a whole (e.g. worlds / processes)


def _shallow(cfg) -> dict[str, Any]:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def finetune_config(**run: Any) -> TrainConfig:
    """The settings chosen for finetuning a cloned actor on 2 CPU cores (learning.trainer, its
    module doc).

    - std: init 0.05, capped at 0.1 (normalised units: 0.5 Nm / 1 Nm on the torques, 0.05 / 0.1
      rad on the arm targets); the cloned actor keeps balancing under that noise, while at 0.3
      it falls often (measured; the note gives the figures).
    - 10 critic-only iterations first (actor frozen), so the first policy gradients use
      advantages from critics that fit the cloned actor's returns instead of random ones.
    - frozen normaliser, fixed small learning rate for the actor (adaptive KL schedule with a
      low ceiling), short 24-step rollouts on 64 worlds.
    - the curriculum starts at its narrow default and widens on success.
    """
    net = dataclasses.replace(default_network(), init_std=0.05, max_std=0.1)
    ppo = PPOConfig(num_steps_per_env=24, num_learning_epochs=4, num_mini_batches=4,
                    learning_rate=3e-4, max_learning_rate=1e-3, desired_kl=0.005,
                    entropy_coef=0.0, freeze_actor_iterations=10, update_normalizer=False)
    return TrainConfig(run=RunConfig(**run), env=EnvConfig(n_envs=64), network=net, ppo=ppo)
