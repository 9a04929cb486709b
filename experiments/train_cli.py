"""`wlm train` glue: config file + flags -> `learning.trainer.Trainer`."""

from __future__ import annotations

from pathlib import Path

from experiments.experiment_paths import found_path
from experiments.run_cleanup import removed_if_refused
from learning.config import ConfigError, read_config_file
from learning.trainer import TrainConfig, Trainer, finetune_config


def build_config(config: Path | None, algo: str | None = None, iterations: int | None = None,
                 seed: int | None = None, init_from: Path | None = None, envs: int | None = None,
                 checkpoint_every: int | None = None,
                 randomization: str | None = None, threads: int | None = None,
                 processes: int | None = None) -> TrainConfig:
    """The config file (strict: unknown keys are errors) or, without one, the finetune preset
    (`learning.trainer.finetune_config`) for a cloned actor and the plain defaults otherwise;
    the flags override it. `threads`: the cores the run may use (0: every core), for recipes
    pinned to one thread so that two runs could share the machine; a data-parallel recipe
    (`run.processes`) shares them among its processes."""
    if config is not None:
        cfg = TrainConfig.from_dict(read_config_file(config))
    elif init_from is not None:
        cfg = finetune_config()
    else:
        cfg = TrainConfig()
    run = {k: v for k, v in (("algo", algo), ("iterations", iterations), ("seed", seed),
                             ("checkpoint_every", checkpoint_every),
                             ("init_from", str(init_from) if init_from else None)) if v is not None}
    env = {k: v for k, v in (("n_envs", envs), ("randomization", randomization)) if v}
    if init_from is None and cfg.run.init_from:
        run["init_from"] = found_path(cfg.run.init_from)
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
