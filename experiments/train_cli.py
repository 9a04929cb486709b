"""`wlm train` glue: config file + flags -> `learning.trainer.Trainer`."""

from __future__ import annotations

from pathlib import Path

from wlm.experiments.experiment_paths import found_path, found_streams
from wlm.experiments.run_cleanup import removed_if_refused
from wlm.learning.config import ConfigError, apply_overrides, changed_keys, read_config_file, to_dict
from wlm.learning.train_config import TrainConfig, finetune_config
from wlm.learning.trainer import Trainer


def build_config(config: Path | None, algo: str | None = None, iterations: int | None = None,
                 seed: int | None = None, init_from: Path | None = None, envs: int | None = None,
                 checkpoint_every: int | None = None,
                 randomization: str | None = None, threads: int | None = None,
                 processes: int | None = None, overrides: tuple[str, ...] = (),
                 base: TrainConfig | None = None) -> TrainConfig:
    """The config file (strict: unknown keys are errors) or, without one, the finetune preset
    (`learning.train_config.finetune_config`) for a cloned actor and the plain defaults otherwise;
    the flags override it. `threads`: the cores the run may use (0: every core), for recipes
    pinned to one thread so that two runs could share the machine; a data-parallel recipe
    (`run.processes`) shares them among its processes. `overrides`: `--set key.sub=value`
    on the file's keys (or the preset's), before the flags. `base`: start from this config
    instead (a resumed run's)."""
    if base is not None:
        cfg = base
    elif config is not None:
        cfg = TrainConfig.from_dict(apply_overrides(read_config_file(config), overrides))
        overrides = ()
    elif init_from is not None:
        cfg = finetune_config()
    else:
        cfg = TrainConfig()
    if overrides:
        cfg = TrainConfig.from_dict(apply_overrides(to_dict(cfg), overrides))
    run = {k: v for k, v in (("algo", algo), ("iterations", iterations), ("seed", seed),
                             ("checkpoint_every", checkpoint_every),
                             ("init_from", str(init_from) if init_from else None)) if v is not None}
    env = {k: v for k, v in (("n_envs", envs), ("randomization", randomization)) if v}
    if init_from is None and cfg.run.init_from:
        run["init_from"] = found_path(cfg.run.init_from)
    if cfg.env.task_streams is not None:  # the shipped library where the recipe names it
        env["task_streams"] = found_streams(cfg.env.task_streams)
    if processes is not None:
        run["processes"] = processes
    processes = run.get("processes", cfg.run.processes)
    if threads and threads < processes:
        raise ConfigError(f"--threads {threads} gives fewer cores than run.processes "
                          f"{processes} needs (one each): pass --processes {threads} too")
    if threads is not None:  # per process; 0 / None: the machine's cores shared among them
        per_process = max(1, threads // processes) if threads else 0
        run["update_threads"] = per_process
        env["n_threads"] = per_process or None
    return cfg.replace(run=run, env=env or None)


def run(name: str, runs_dir: Path = Path("runs"), resume: bool = False, echo=print,
        **kwargs) -> Trainer:
    """Train (or, with resume, continue) the run runs_dir/name; only --iterations may change
    on a resume."""
    if resume:
        check_resume(runs_dir / name, **kwargs)
        trainer = Trainer(None, runs_dir / name, resume=True, echo=echo,
                          iterations=kwargs.get("iterations"))
    else:
        with removed_if_refused(runs_dir / name):  # the config's and checkpoint's checks
            trainer = Trainer(build_config(**kwargs), runs_dir / name, echo=echo)
    try:
        trainer.run()
    finally:
        trainer.close()
    return trainer


def check_resume(run_dir: Path, config: Path | None = None, iterations: int | None = None,
                 **flags) -> None:
    """ConfigError unless the config asked for (the saved one, then `--config`, `--set` and
    the flags) is the saved one: a resume continues a run as it was; only its iteration budget
    may change."""
    import json

    saved_file = run_dir / "config.json"
    if not saved_file.is_file():
        return  # the trainer says there is no run to resume
    saved = TrainConfig.from_dict(json.loads(saved_file.read_text()))
    given = {k: v for k, v in flags.items() if v not in (None, ())}
    if config is None and not given:
        return
    base = None if config is not None else saved
    asked = build_config(config, base=base, iterations=saved.run.iterations, **given)
    changed = [k for k in changed_keys(saved, asked) if k != "run.iterations"]
    if changed:
        raise ConfigError(f"--resume continues {run_dir} under its saved config; only "
                          f"--iterations may change, not {', '.join(changed)}")
