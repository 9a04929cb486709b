"""The experiments' configs as typed dataclasses, loaded as strictly as learning's.

One frozen dataclass per experiment kind (`KINDS`), with the defaults its runner applies; a TOML
table is read through `learning.config.from_dict` (unknown keys, wrong types and bad ranges are
one-line `ConfigError`s), and names are checked against the registries: controllers
(hybrid.controllers), tasks (experiments.task_registry), disturbance cases (sim.disturbances).

The run folder records the config as written (the TOML's keys, `[tiny]` and `--set` applied),
not the defaults filled in, so that a result folder's config.json and its digest stay those of
the file it was made from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from wlm.learning.config import ConfigError, FromDict, from_dict, require_non_negative, require_positive


def _controllers(cfg) -> None:
    from wlm.hybrid.controllers import CONTROLLERS

    for entry in cfg.controllers:
        if entry.controller not in CONTROLLERS:
            raise ConfigError(f"{type(cfg).__name__}.controllers: "
                              f"{CONTROLLERS.unknown(entry.controller)}")


def _disturbances(cfg) -> None:
    from wlm.sim.disturbances import disturbance

    for name in cfg.disturbances:
        try:
            disturbance(name)
        except KeyError as exc:
            raise ConfigError(f"{type(cfg).__name__}.disturbances: {exc.args[0]}") from None


@dataclass(frozen=True)
class ControllerEntry(FromDict):
    """One [[controllers]] row: a registered controller, its table label, its policy file."""

    label: str = ""
    controller: str = "wbc"
    checkpoint: str = ""  # "" : the shipped policy (controllers that use one)


@dataclass(frozen=True)
class ComparisonConfig(FromDict):
    """The paper's test for each controller under each disturbance (experiments.comparison)."""

    kind: str = "comparison"
    name: str = ""
    repetitions: int = 2024  # episodes per velocity case
    steps: int = 500
    seed: int = 0
    disturbances: tuple[str, ...] = ("nominal",)
    controllers: tuple[ControllerEntry, ...] = ()
    episodes_per_shard: int = 128
    orientations: bool = False  # also command gripper orientations (sim.rollout)

    def __post_init__(self):
        require_positive(self, "repetitions", "steps", "episodes_per_shard")
        require_non_negative(self, "seed")
        _controllers(self)
        _disturbances(self)


@dataclass(frozen=True)
class RobustnessConfig(FromDict):
    """The comparison's table under the robustness cases (experiments.comparison)."""

    kind: str = "robustness"
    name: str = ""
    repetitions: int = 2024
    steps: int = 500
    seed: int = 0
    disturbances: tuple[str, ...] = ("nominal",)
    controllers: tuple[ControllerEntry, ...] = ()
    episodes_per_shard: int = 128

    def __post_init__(self):
        ComparisonConfig.__post_init__(self)


@dataclass(frozen=True)
class TasksConfig(FromDict):
    """Task success rates for each controller (experiments.task_table)."""

    kind: str = "tasks"
    name: str = ""
    episodes: int = 100
    seed: int = 0
    episodes_per_shard: int = 10
    tasks: tuple[str, ...] | None = None  # None: every registered task
    controllers: tuple[ControllerEntry, ...] = ()
    filmstrip_controller: str = "wbc"
    disturbances: tuple[str, ...] = ("nominal",)

    def __post_init__(self):
        from wlm.experiments.task_registry import TASKS
        from wlm.hybrid.controllers import CONTROLLERS

        require_positive(self, "episodes", "episodes_per_shard")
        require_non_negative(self, "seed")
        _controllers(self)
        _disturbances(self)
        for task in self.tasks or ():
            if task not in TASKS:
                raise ConfigError(f"TasksConfig.tasks: {TASKS.unknown(task)}")
        if self.filmstrip_controller not in CONTROLLERS:
            raise ConfigError(f"TasksConfig.filmstrip_controller: "
                              f"{CONTROLLERS.unknown(self.filmstrip_controller)}")


@dataclass(frozen=True)
class AblationVariant(FromDict):
    """One [[variants]] row: the algorithm and which of curriculum and cloning it keeps."""

    label: str = ""
    algo: str = "acppo"
    curriculum: bool = False
    from_bc: bool = False

    def __post_init__(self):
        if self.algo not in ("acppo", "ppo"):
            raise ConfigError(f"AblationVariant.algo must be acppo or ppo, got {self.algo!r}")


@dataclass(frozen=True)
class AblationConfig(FromDict):
    """Training variants over seeds, each evaluated by the paper's test (experiments.ablation)."""

    kind: str = "ablation"
    name: str = ""
    seeds: tuple[int, ...] = (0,)
    iterations: int = 60
    checkpoint_every: int = 10
    n_envs: int | None = None  # None: the training config's
    bc_checkpoint: str = ""  # "": the shipped cloned actor
    finetune_config: str = ""  # "": learning/policies/finetune.yaml
    scratch_config: str = ""  # "": the trainer's from-scratch defaults
    eval_repetitions: int = 4
    eval_steps: int = 500
    variants: tuple[AblationVariant, ...] = ()

    def __post_init__(self):
        require_positive(self, "iterations", "checkpoint_every", "n_envs", "eval_repetitions",
                         "eval_steps")
        require_non_negative(self, "seeds")


KINDS: dict[str, type] = {"comparison": ComparisonConfig, "robustness": RobustnessConfig,
                          "tasks": TasksConfig, "ablation": AblationConfig}


def typed(name: str, record: dict[str, Any]):
    """The typed config of experiment `name` from its record, or ConfigError saying why."""
    kind = record.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"experiment {name!r} has unknown kind {kind!r}; one of "
                          f"{', '.join(KINDS)}")
    try:
        return from_dict(KINDS[kind], record)
    except ConfigError as exc:
        raise ConfigError(f"experiment {name!r}: {exc}") from None
