"""`wlm bc` glue: the whole-body controller as the expert of `learning.bc_pipeline`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from wlm.experiments.experiment_paths import found_streams
from wlm.experiments.run_cleanup import removed_if_refused
from wlm.learning.bc_pipeline import BCRunConfig, cli_overrides, run_behavior_cloning
from wlm.learning.config import apply_overrides, read_config_file, to_dict


def expert_factory(name: str):
    """n_envs -> the named WBC (`wlm eval -c` names: wbc, wbc_offset, ...) for a batch."""
    from wlm.hybrid.controllers import CONTROLLERS, build_controller, expert_names

    if name not in CONTROLLERS or not CONTROLLERS[name].expert:
        raise ValueError(f"expert_controller {name!r} is not a whole-body controller; one of "
                         f"{', '.join(expert_names())}")
    return lambda n_envs: build_controller(name, n_envs)


def with_found_stream_paths(cfg: BCRunConfig) -> BCRunConfig:
    """The task-command libraries where the recipe names them, from any working directory."""
    rollout = cfg.dagger.rollout
    return dataclasses.replace(
        cfg, expert=dataclasses.replace(cfg.expert,
                                        task_streams=found_streams(cfg.expert.task_streams)),
        dagger=dataclasses.replace(cfg.dagger, rollout=dataclasses.replace(
            rollout, task_streams=found_streams(rollout.task_streams))))


def run(out_dir: Path, config: Path | None = None, data: Path | list[Path] | None = None,
        echo=print, fly_expert: bool = False, set_keys: tuple[str, ...] = (),
        **overrides) -> dict:
    """set_keys: dotted `key=value` overrides of the config (`--set dagger.rounds=4`), applied
    before the flags."""
    base = read_config_file(config) if config else to_dict(BCRunConfig())
    cfg = BCRunConfig.from_dict(apply_overrides(base, set_keys))
    cfg = cli_overrides(cfg, **overrides)
    from wlm.experiments.task_commands import ensure

    cfg = with_found_stream_paths(cfg)
    for streams in (cfg.expert.task_streams, cfg.dagger.rollout.task_streams):
        ensure(streams, echo=echo)  # a missing task-command library is harvested first
    expert = expert_factory(cfg.expert_controller)
    scenes = None
    if cfg.dagger.scenes.enabled:
        from wlm.experiments.scene_dagger import TaskSceneRollouts

        scenes = TaskSceneRollouts(cfg.dagger.scenes, expert, echo=echo)
    with removed_if_refused(out_dir):
        return run_behavior_cloning(cfg, out_dir, expert_factory=expert, data_path=data,
                                     progress=True, echo=echo, fly_expert=fly_expert,
                                     scene_rollouts=scenes)
