"""The `wlm` command line: one entry point for every job of the toolkit.

Options mean the same everywhere: `-n/--episodes` is the number of episodes (one world each) per
test case (`generate` has one case: the whole dataset), `-o/--out` the file or folder a command
writes, `--json` one JSON object on stdout instead of the human-readable figures (progress goes to
stderr), `--seed` the seed of every random draw (>= 0).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from importlib.metadata import PackageNotFoundError, version as package_version
from enum import Enum
from pathlib import Path

# the gripper camera renders offscreen: a headless GL context unless the caller chose one (read
# when mujoco is first imported, so before anything imports it)
os.environ.setdefault("MUJOCO_GL", "egl")

import typer
import typer.core

# typer vendors its own click; its usage errors are this class (typer.BadParameter's base)
UsageError = typer.BadParameter.__mro__[1]

from wlm.experiments.cli_options import (SEED_MAX, backend_or_exit, check_writable,  # noqa: E402
                                         optional_ray_address, ray_option, workers_option)
from wlm.experiments.experiment_cli import experiment  # noqa: E402
from wlm.hybrid.controllers import CONTROLLERS, controller_spec, teleop_modes  # noqa: E402

class OneLineUsageError(UsageError):
    """A usage error shown as the tool's own errors are: one `error:` line, exit code 2 (click's
    usage lines and help hint above it would make four)."""

    def show(self, file=None) -> None:
        typer.echo(f"error: {self.format_message()}", file=file, err=file is None)


def _one_line(exc: UsageError) -> UsageError:
    if isinstance(exc, OneLineUsageError) or type(exc).__name__ == "NoArgsIsHelpError":
        return exc  # a bare `wlm` or `wlm bench` prints its help, as asked
    return OneLineUsageError(exc.format_message(), exc.ctx)


class OneLineErrorGroup(typer.core.TyperGroup):
    def make_context(self, *args, **kwargs):
        try:
            return super().make_context(*args, **kwargs)
        except UsageError as exc:
            raise _one_line(exc) from None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except UsageError as exc:
            raise _one_line(exc) from None
        except OSError as exc:  # the machine said no (a disk full, a path it cannot create)
            if ctx.parent is not None:
                raise  # the outermost group reports it, once
            where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            typer.echo(f"error: {where}{exc.strerror or exc}", err=True)
            raise typer.Exit(1) from None

    def resolve_command(self, ctx, args):
        name, cmd, rest = super().resolve_command(ctx, args)
        for param in getattr(cmd, "params", ()):
            listed = _REGISTERED_HELP.get((name, param.name))
            if listed is not None:  # what is registered now, a plugin's or a test's included
                param.help = listed()
        return name, cmd, rest


def _controller_help() -> str:
    return "a registered controller: " + ", ".join(CONTROLLERS)


def _task_help() -> str:
    from wlm.experiments.task_registry import TASKS

    return "a registered task: " + "; ".join(f"{n} ({t.help})" if t.help else n
                                             for n, t in TASKS.items())


# (command, parameter) -> its help, listing the registry's names when the command is asked for
# (the task registry imports every scene: not for `wlm --help`)
_REGISTERED_HELP = {
    ("eval", "controller"): _controller_help, ("task", "controller"): _controller_help,
    ("shards", "controller"): _controller_help, ("task", "task"): _task_help,
    ("teleop", "mode"): lambda: "a teleop mode: " + ", ".join(teleop_modes()),
    ("teleop", "scene"): lambda: "drive in a task's scene, as `wlm task` episode 0 of --seed "
                                 "draws it (default: flat ground); " + _task_help(),
}


def registered_controller(name: str) -> str:
    """Typer callback: a controller registered now (hybrid.controllers), else a usage error."""
    if name not in CONTROLLERS:
        raise typer.BadParameter(CONTROLLERS.unknown(name))
    return name


def registered_task(name: str | None) -> str | None:
    """Typer callback: a task registered now (experiments.task_registry), else a usage error."""
    from wlm.experiments.task_registry import TASKS

    if name is not None and name not in TASKS:
        raise typer.BadParameter(TASKS.unknown(name))
    return name


def registered_scene(name: str | None) -> str | None:
    """Typer callback of --scene: a registered task's scene, else a usage error."""
    from wlm.experiments.task_registry import TASKS

    if name is not None and name not in TASKS:
        raise typer.BadParameter(f"unknown scene {name!r}; one of {', '.join(TASKS)}")
    return name


def teleop_mode(name: str) -> str:
    if name not in teleop_modes():
        raise typer.BadParameter(f"unknown teleop mode {name!r}; one of "
                                 f"{', '.join(teleop_modes())}")
    return name


# rich_markup_mode=None: errors print as plain text, not a boxed panel
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  cls=OneLineErrorGroup,
                  help="Loco-manipulation toolkit for an arm-equipped wheel-legged robot.")
bench_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, cls=OneLineErrorGroup,
                        help="Benchmarks that print their figures.")
app.add_typer(bench_app, name="bench")
app.command("experiment")(experiment)


DIST_NAME = "wheel-legged-manipulation"


def _print_version(value: bool) -> None:
    if value:
        try:
            typer.echo(f"wlm {package_version(DIST_NAME)}")
        except PackageNotFoundError:  # run from a source tree that was never installed
            typer.echo("wlm (not installed: no version)")
        raise typer.Exit()


@app.callback()
def _setup(
    _version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                  help="print the package version and exit"),
) -> None:
    # one plain line per warning in a terminal tool, not Python's source-line echo
    warnings.formatwarning = lambda message, category, *args, **kwargs: f"warning: {message}\n"


def episodes_option(default: int | None, help: str = "episodes (one world each) per case",
                    max: int = 10_000):
    return typer.Option(default, "--episodes", "-n", min=1, max=max, help=help)


def old_repetitions_option():
    return typer.Option(None, "--repetitions", min=1, max=10_000, hidden=True,
                        help="deprecated spelling of -n/--episodes")


def renamed(old_value, new_value, old: str, new: str):
    """The value given under a deprecated option name, with a note on stderr; else the new one."""
    if old_value is None:
        return new_value
    typer.echo(f"warning: {old} is deprecated; use {new}", err=True)
    return old_value


def check_recording_folder(path: Path | None) -> None:
    """A usage error (one line, exit 2) unless `--record-dataset` can be recorded into."""
    if path is None:
        return
    from wlm.learning.recording import RecordingError, check_folder

    check_writable(path, "--record-dataset", folder=True)
    try:
        check_folder(path)
    except RecordingError as exc:
        raise typer.BadParameter(str(exc), param_hint="--record-dataset") from None


def config_file(path: Path | None) -> Path | None:
    """Typer callback of --config: a relative path as given where it exists from the working
    directory, else the package's file of that name (learning/policies/finetune.yaml names the
    shipped recipe from anywhere)."""
    from wlm.experiments.experiment_paths import found_path

    return None if path is None else Path(found_path(path))


def finite(value: float | None) -> float | None:
    """Typer callback: reject NaN and infinities (range checks let NaN through)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value} is not a finite number")
    return value


def load_policy_or_exit(source: Path, hint: str):
    """The PolicyController of a checkpoint or TorchScript file, else one error line, exit 2."""
    from wlm.learning.checkpoint import CheckpointMismatchError
    from wlm.learning.policy import PolicyController

    if not source.is_file():
        raise typer.BadParameter(f"no policy file at {source}", param_hint=hint)
    if source.stat().st_size == 0:
        typer.echo(f"error: {source}: empty file, not a readable checkpoint or TorchScript policy",
                   err=True)
        raise typer.Exit(2)
    try:
        return PolicyController.load(source, torch_threads=None)
    except CheckpointMismatchError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    except Exception as exc:  # a truncated or foreign file: torch, zip or pickle errors
        first = str(exc).splitlines()[0] if str(exc) else ""
        typer.echo(f"error: {source}: not a readable checkpoint or TorchScript policy "
                   f"({type(exc).__name__}: {first})", err=True)
        raise typer.Exit(2) from exc


CONFIG_READ_ERRORS: tuple[type[Exception], ...] = (json.JSONDecodeError, UnicodeDecodeError)


def _config_read_errors() -> tuple[type[Exception], ...]:
    """Errors of a malformed config file (YAML's only when PyYAML is there)."""
    try:
        import yaml
    except ImportError:
        return CONFIG_READ_ERRORS
    return (*CONFIG_READ_ERRORS, yaml.YAMLError)


def error_line(exc: Exception, config: Path | None = None) -> str:
    """One line for an error; a malformed config file's parser message names file and line."""
    mark = getattr(exc, "problem_mark", None)  # PyYAML's MarkedYAMLError
    if mark is not None:
        return f"{config}: not valid YAML ({exc.problem}, line {mark.line + 1})"
    if isinstance(exc, json.JSONDecodeError):
        return f"{config}: not valid JSON ({exc.msg}, line {exc.lineno})"
    if isinstance(exc, UnicodeDecodeError):
        return f"{config}: not a text file (a config is YAML or JSON in UTF-8)"
    return " ".join(str(exc).split())


def _echo_err(message: str) -> None:
    typer.echo(message, err=True)


def _quiet(_message: str) -> None:
    pass


@bench_app.command("sim")
def bench_sim(
    envs: int = typer.Option(256, "--envs", min=1, max=65536, help="number of batched worlds"),
    steps: int = typer.Option(100, "--steps", min=1, max=100_000,
                              help="control steps (50 Hz) per repeat"),
    threads: int = typer.Option(0, "--threads", min=0, max=256,
                                help="physics threads (0: every core)"),
    repeats: int = typer.Option(3, "--repeats", min=1, help="best of this many runs per side"),
    driver: str = typer.Option("policy", "--driver",
                               help="who picks the replayed actions: policy or wbc (standing "
                                    "robots) or hold (zero torques, no balance)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
):
    """Env-steps/s of the batched world next to raw mujoco.rollout of the same physics."""
    from wlm.experiments.evaluate import build_controller
    from wlm.sim.benchmark import run

    if driver not in ("policy", "wbc", "hold"):
        raise typer.BadParameter(f"{driver!r}: one of policy, wbc, hold", param_hint="--driver")
    controller = None if driver == "hold" else build_controller(driver, envs)
    result = run(n_envs=envs, control_steps=steps, n_threads=threads or None, repeats=repeats,
                 controller=controller, driver=driver)
    if as_json:
        typer.echo(json.dumps(result.as_dict()))
        return
    typer.echo(f"batched world: {result.world_env_steps_per_s:,.0f} env-steps/s "
               f"({result.world_physics_steps_per_s:,.0f} physics steps/s, observation included)")
    typer.echo(f"raw rollout  : {result.raw_physics_steps_per_s:,.0f} physics steps/s")
    typer.echo(f"ratio        : {result.ratio:.2f} (per repeat {result.ratio_min:.2f}-"
               f"{result.ratio_max:.2f}; {envs} envs, {result.n_threads} threads, "
               f"{result.physics_steps_per_control} physics steps per control step; actions of "
               f"the {result.driver}, {100 * result.standing_fraction:.0f} % of the robots up)")


@bench_app.command("wbc")
def bench_wbc(
    steps: int = typer.Option(300, "--steps", min=10, max=100_000, help="control steps per preset"),
    preset: list[str] = typer.Option(None, "--preset",
                                     help="WBC preset(s) of wbc.config.PRESETS (default: all)"),
    worlds: int = typer.Option(16, "--worlds", min=1, max=4096,
                               help="worlds stepped together (figures per world-step)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
):
    """Per-stage time of a WBC control step (Pinocchio, balance, QP, proxsuite, IK), per preset."""
    from wlm.wbc.benchmark import run
    from wlm.wbc.config import PRESETS

    chosen = tuple(preset) if preset else tuple(PRESETS)
    unknown = [p for p in chosen if p not in PRESETS]
    if unknown:
        raise typer.BadParameter(f"no preset {unknown[0]!r}; choose from {', '.join(PRESETS)}",
                                 param_hint="--preset")
    result = run(chosen, steps=steps, worlds=worlds)
    if as_json:
        typer.echo(json.dumps(result))
        return
    for name, r in result.items():
        stages = ", ".join(f"{k} {v:.3f}" for k, v in r["stages_median_ms"].items())
        typer.echo(f"{name:11s} {r['total_median_ms']:.3f} ms median per world-step, {worlds} "
                   f"worlds together ({stages}; proxsuite whole-body solve "
                   f"{r['proxsuite_wholebody_solve_median_ms']:.3f}; other "
                   f"{r['other_mean_ms']:.3f} mean); one world alone "
                   f"{r['single_world_median_ms']:.3f}")


@bench_app.command("shards")
def bench_shards(
    controller: str = typer.Option("policy", "--controller", "-c", callback=registered_controller,
                                   help="a `wlm eval -c` name: wbc, policy, hybrid, ..."),
    shards: int = typer.Option(8, "--shards", min=1, max=10_000),
    episodes_per_shard: int = typer.Option(8, "--episodes-per-shard", min=1, max=10_000),
    steps: int = typer.Option(500, "--steps", min=1, max=100_000),
    workers: list[int] = typer.Option(None, "--workers", min=1, max=4096,
                                      help="worker counts to compare (default: 1 and 2)"),
    repeats: int = typer.Option(2, "--repeats", min=1, max=100),
    no_ray: bool = typer.Option(False, "--no-ray", help="local processes instead of Ray"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
):
    """Wall-clock of one sharded evaluation on 1, 2, ... warmed-up Ray workers, and speed-ups."""
    from wlm.experiments.shard_benchmark import run

    if not no_ray:
        backend_or_exit(1, "local")
    result = run(controller, shards, episodes_per_shard, steps,
                 tuple(workers) if workers else (1, 2), repeats, ray=not no_ray)
    if as_json:
        typer.echo(json.dumps(result))
        return
    for w, walls in result["wall_s"].items():
        typer.echo(f"{w} worker(s): {', '.join(f'{x:.1f}' for x in walls)} s, speed-up "
                   f"{result['speedup_median'][w]:.2f}")


@bench_app.command("train")
def bench_train(
    config: Path = typer.Option(Path("learning/policies/finetune.yaml"), "--config",
                                callback=config_file,
                                help="training config (YAML/JSON) whose iterations to time"),
    envs: int = typer.Option(None, "--envs", min=1, max=65536, help="override the config's worlds"),
    threads: int = typer.Option(0, "--threads", min=0, max=256,
                                help="the cores in all, shared among the config's processes "
                                     "(0: every core)"),
    processes: int = typer.Option(None, "--processes", min=1, max=64,
                                  help="data-parallel processes, overriding run.processes (at "
                                       "most one a core)"),
    repeats: int = typer.Option(5, "--repeats", min=1, help="timed iterations (after 1 warm-up)"),
    bound: bool = typer.Option(False, "--bound",
                               help="also time each iteration on one core: the ratio no schedule "
                                    "of the same work on these threads could beat"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
):
    """Env-steps/s of whole training iterations next to raw mujoco.rollout of the same steps."""
    from wlm.experiments.experiment_paths import found_path
    from wlm.learning.benchmark import run
    from wlm.learning.config import ConfigError, read_config_file

    if not config.is_file():
        raise typer.BadParameter(f"no config file at {config}", param_hint="--config")
    try:
        init_from = (read_config_file(config).get("run") or {}).get("init_from")
        result = run(config, repeats=repeats, n_envs=envs, n_threads=threads or None, bound=bound,
                     init_from=found_path(init_from) if init_from else None, processes=processes)
    except (ConfigError, *_config_read_errors()) as exc:
        typer.echo(f"error: {error_line(exc, config)}", err=True)
        raise typer.Exit(2) from exc
    if as_json:
        typer.echo(json.dumps(result.as_dict()))
        return
    typer.echo(f"training : {result.train_env_steps_per_s:,.0f} env-steps/s (collect + update, "
               f"{result.n_envs} worlds x {result.steps_per_env} steps in {result.processes} "
               f"process(es), {result.iteration_s:.2f} s per iteration)")
    typer.echo(f"actor    : {result.init_from or 'random weights'} (the config's starting actor)")
    typer.echo(f"raw      : {result.raw_env_steps_per_s:,.0f} env-steps/s (the same steps "
               f"replayed by mujoco.rollout, {result.n_threads} threads)")
    typer.echo(f"ratio    : {result.ratio:.2f} (min {result.ratio_min:.2f}, max "
               f"{result.ratio_max:.2f} over {result.repeats} repeats)")
    typer.echo("split    : " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in result.split.items()))
    if result.ratio_bound is not None:
        typer.echo(f"bound    : {result.ratio_bound:.2f} (one core takes "
                   f"{result.single_core_iteration_s:.2f} s per iteration; no schedule of that "
                   f"work on {result.n_threads} threads finishes in under 1/{result.n_threads} "
                   "of it)")


@app.command()
def demo(
    episodes: int = episodes_option(2),
    repetitions: int = old_repetitions_option(),
    steps: int = typer.Option(500, "--steps", min=1, max=100_000, help="control steps at 50 Hz"),
    seed: int = typer.Option(0, "--seed", min=0, max=SEED_MAX, help="seed of the test's commands and targets"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object per controller"),
    out: Path = typer.Option(Path("wlm_demo"), "--out", "-o",
                             help="folder for the replays and the tracking plot"),
    show: bool = typer.Option(True, "--show/--no-show",
                              help="also record one fan task episode per controller: an offline "
                                   "HTML replay each and a tracking plot"),
    task_seconds: float = typer.Option(None, "--task-seconds", min=0.1, max=60.0,
                                       help="cut the recorded episodes short (simulated s)"),
):
    """The paper's simulation test with the WBC, the shipped policy and the hybrid: one table,
    and a replay and a tracking plot of one task episode per controller."""
    from wlm.experiments.demo import run_demo, show_episodes

    episodes = renamed(repetitions, episodes, "--repetitions", "-n/--episodes")
    if show:
        check_writable(out, "--out", folder=True)
    echo = _echo_err if as_json else typer.echo
    controllers = ("wbc", "policy", "hybrid")
    results = run_demo(controllers, repetitions=episodes, steps=steps, seed=seed, echo=echo)
    if show:
        echo("")
        shown = show_episodes(controllers, out, seed=seed, time_limit=task_seconds, echo=echo)
        for name, path in shown["replays"].items():
            outcome, t = shown["outcomes"][name]
            echo(f"replay ({name}, {outcome} at {t:.2f} s): {path}")
        echo(f"tracking plot: {shown['plot']}")
        echo("the replays are self-contained HTML: open them in a browser, no server needed")
    if as_json:
        typer.echo(json.dumps(results))


class DatasetFormat(str, Enum):
    robomimic = "robomimic"
    minari = "minari"


@app.command()
def generate(
    out: Path = typer.Option(None, "--out", "-o",
                             help="robomimic: the HDF5 file (default data/expert.h5); minari: "
                             "the datasets folder (default $MINARI_DATASETS_PATH, else "
                             "~/.minari/datasets), which gets <dataset-id>/"),
    episodes: int = episodes_option(64, "episodes (one world each) in the dataset", 10_000_000),
    steps: int = typer.Option(250, "--steps", min=1, max=100_000,
                              help="control steps (50 Hz) per episode"),
    envs_per_shard: int = typer.Option(16, "--envs-per-shard", min=1, max=1024),
    workers: int = workers_option(),
    seed: int = typer.Option(0, "--seed", min=0, max=SEED_MAX, help="seed of commands, targets and pushes"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as one JSON object"),
    ray: str = ray_option(),
    fmt: DatasetFormat = typer.Option(DatasetFormat.robomimic, "--format",
                                      help="robomimic's HDF5 layout or a Minari dataset "
                                      "(extra minari) that minari.load_dataset reads"),
    dataset_id: str = typer.Option("wheel-legged/wbc-expert-v0", "--dataset-id",
                                   help="the Minari dataset's id, (namespace/)name-v<N> "
                                   "(--format minari)"),
):
    """Roll out the WBC expert over randomised commands and record a dataset (resumable)."""
    from wlm.experiments.generate import GenerateConfig, MinariOutput
    from wlm.experiments.generate import generate as run
    from wlm.learning.dataset import DatasetError

    if fmt is DatasetFormat.minari:
        from wlm.learning.minari_dataset import check_dataset_id, default_root, require_minari

        try:
            require_minari()
        except DatasetError as exc:
            raise typer.BadParameter(str(exc), param_hint="--format") from None
        try:
            check_dataset_id(dataset_id)
        except DatasetError as exc:
            raise typer.BadParameter(str(exc), param_hint="--dataset-id") from None
        target = MinariOutput(out or default_root(), dataset_id)
        check_writable(target.root, "--out", folder=True)
    else:
        target = out or Path("data/expert.h5")
        check_writable(target, "--out")
    cfg = GenerateConfig(episodes=episodes, steps=steps, envs_per_shard=envs_per_shard, seed=seed)
    try:
        summary = run(cfg, target, echo=_echo_err if as_json else typer.echo,
                      backend=backend_or_exit(workers, ray))
    except DatasetError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    if as_json:
        typer.echo(json.dumps(summary))


RANDOMIZATION_HELP = ("domain-randomisation preset of sim.randomization (none, robust); "
                      "overrides the config's")


def _preset(name: str | None) -> str | None:
    """A known randomisation preset name (or None), else a usage error."""
    from wlm.sim.randomization import RANDOMIZATION_PRESETS

    if name is not None and name not in RANDOMIZATION_PRESETS:
        raise typer.BadParameter(f"unknown preset {name!r}; choose from "
                                 f"{', '.join(RANDOMIZATION_PRESETS)}", param_hint="--randomization")
    return name


def controller_option():
    return typer.Option("wbc", "--controller", "-c", callback=registered_controller,
                        help=_controller_help())


@app.command("eval")
def eval_cmd(
    controller: str = controller_option(),
    episodes: int = episodes_option(4, "episodes (one world each) per velocity case (the paper "
                                    "uses 2024)"),
    repetitions: int = old_repetitions_option(),
    steps: int = typer.Option(500, "--steps", min=1, max=100_000, help="control steps at 50 Hz"),
    seed: int = typer.Option(0, "--seed", min=0, max=SEED_MAX),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="policy checkpoint (policy, hybrid)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    out: Path = typer.Option(None, "--out", "-o", help="also write per-episode rows here (CSV; "
                             "a .json name: a JSON array of rows)"),
    csv_out: Path = typer.Option(None, "--csv", hidden=True, help="deprecated spelling of -o/--out"),
    disturbance: str = typer.Option("nominal", "--disturbance", "-d",
                                    help="robustness case from sim.disturbances, or key=value pairs "
                                    "such as 'push=11,payload=1.2'"),
    orientations: bool = typer.Option(False, "--orientations", help="also command gripper "
                                      "orientations with each fresh target, over the ranges the "
                                      "tasks need (sim.rollout.OrientationDraws)"),
    episodes_per_shard: int = typer.Option(128, "--episodes-per-shard", min=1, max=10_000,
                                           help="episodes per case in one shard (a run of at "
                                           "most this many is one shard, run here)"),
    workers: int = workers_option(),
    ray: str = ray_option(),
):
    """Run the paper's simulation test for one controller and print its figures.

    Runs of more than --episodes-per-shard episodes split into seeded shards that run side by
    side (--workers, --ray); with -o, finished shards are kept in <out>.parts/ and a rerun
    resumes there."""
    from wlm.experiments.evaluate import ShardingConfig, evaluate, format_summary
    from wlm.sim.disturbances import disturbance as disturbance_case

    try:
        case = disturbance_case(disturbance)
    except KeyError as exc:
        raise typer.BadParameter(exc.args[0], param_hint="--disturbance") from None

    if checkpoint is not None and not checkpoint.is_file():
        raise typer.BadParameter(f"no checkpoint file at {checkpoint}", param_hint="--checkpoint")
    if checkpoint is not None and controller_spec(controller).uses_policy:
        load_policy_or_exit(checkpoint, "--checkpoint")  # fail now, not after the WBC cases
    episodes = renamed(repetitions, episodes, "--repetitions", "-n/--episodes")
    out = renamed(csv_out, out, "--csv", "-o/--out")
    check_writable(out, "--out")
    sharding = ShardingConfig(episodes_per_shard, backend_or_exit(workers, ray))
    parts = out.with_name(out.name + ".parts") if out is not None else None
    from wlm.sim.protocol import ProtocolConfig
    from wlm.sim.rollout import OrientationDraws

    from wlm.experiments.shards import ShardStoreError

    protocol = ProtocolConfig(orientations=OrientationDraws() if orientations else None)
    try:
        summary, rows = evaluate(controller, episodes, steps, seed, checkpoint,
                                 progress=not as_json, protocol=protocol, disturbance=case,
                                 sharding=sharding, parts=parts)
    except ShardStoreError as exc:  # <out>.parts of another run, or a corrupt shard in it
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if out is not None:
        import shutil

        from wlm.experiments.tables import write_csv, write_json_rows

        # the name says the format: JSON rows for .json, else CSV
        (write_json_rows if out.suffix.lower() == ".json" else write_csv)(out, rows)
        if parts.exists():
            shutil.rmtree(parts)
    typer.echo(json.dumps(summary) if as_json else format_summary(summary))


@app.command("task")
def task_cmd(
    task: str = typer.Argument(..., callback=registered_task, metavar="TASK",
                               help="a registered task (door, fan, ...)"),
    controller: str = controller_option(),
    episodes: int = episodes_option(20, "episodes (one seeded scene and world each)"),
    seed: int = typer.Option(0, "--seed", min=0, max=SEED_MAX),
    checkpoint: Path = typer.Option(None, "--checkpoint",
                                    help="policy checkpoint (policy, hybrid)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    record: Path = typer.Option(None, "--record", "--out", "-o",
                                help="write an offline HTML replay of the first episode here"),
    episodes_per_shard: int = typer.Option(10, "--episodes-per-shard", min=1, max=100_000,
                                           help="episodes in one shard (shards run side by side)"),
    disturbance: str = typer.Option("nominal", "--disturbance", "-d",
                                    help="robustness case from sim.disturbances (as `wlm eval "
                                    "-d`), or key=value pairs such as 'push=10,at=1.5' (a push "
                                    "during the approach) or 'friction=0.4'"),
    workers: int = workers_option(),
    ray: str = ray_option(),
    record_dataset: Path = typer.Option(None, "--record-dataset", metavar="DIR",
                                        help="record every episode as training data in this "
                                        "folder, one HDF5 file each (learning.recording)"),
):
    """Run seeded episodes of a task for one controller: success rate, time, failures by cause.

    Door: success is the hinge opened >= 0.5 rad within 20 s; door_push: and the robot's base
    past the frame line (tasks.door). Fan: the knob turned past its next detent (within
    0.1 rad of it) within 10 s (tasks.fan)."""
    from wlm.experiments.task import TaskSharding, format_task_summary, run_task
    from wlm.sim.disturbances import disturbance as disturbance_case

    try:
        disturbance_case(disturbance)
    except KeyError as exc:
        raise typer.BadParameter(exc.args[0], param_hint="--disturbance") from None
    if checkpoint is not None and not checkpoint.is_file():
        raise typer.BadParameter(f"no checkpoint file at {checkpoint}", param_hint="--checkpoint")
    if checkpoint is not None and controller_spec(controller).uses_policy:
        load_policy_or_exit(checkpoint, "--checkpoint")  # fail now, not after an episode
    check_writable(record, "--record")
    check_recording_folder(record_dataset)
    sharding = TaskSharding(episodes_per_shard, backend_or_exit(workers, ray))
    summary = run_task(task, controller, episodes, seed, checkpoint, record,
                       progress=None if as_json else _echo_err, sharding=sharding,
                       disturbance=disturbance, record_dataset=record_dataset)
    typer.echo(json.dumps(summary) if as_json else format_task_summary(summary))


@app.command()
def teleop(
    mode: str = typer.Option("hybrid", "--mode", callback=teleop_mode,
                             help="a teleop mode: wbc, policy, hybrid"),
    host: str = typer.Option("127.0.0.1", "--host", help="address the control page listens on"),
    port: int = typer.Option(8765, "--port", min=0, max=65535, help="page port (0: any free)"),
    script: Path = typer.Option(None, "--script", help="replay timed commands (JSON lines/CSV)"),
    record: Path = typer.Option(None, "--record", "--out", "-o",
                                help="write a self-contained HTML replay here"),
    seconds: float = typer.Option(None, "--seconds", min=0.02, callback=finite,
                                  help="stop after this sim time"),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="policy checkpoint"),
    seed: int = typer.Option(0, "--seed", min=0, max=SEED_MAX, help="seed of the world's initial state"),
    scene: str = typer.Option(None, "--scene", metavar="TASK", callback=registered_scene,
                              help="drive in a task's scene, as `wlm task` episode 0 of --seed "
                                   "draws it (default: flat ground)"),
    record_dataset: Path = typer.Option(None, "--record-dataset", metavar="DIR",
                                        help="record every episode (a reset starts the next) "
                                        "as training data in this folder (learning.recording)"),
):
    """Drive the robot from a browser page (keyboard, sliders, gamepad), in real time at 50 Hz."""
    from wlm.hybrid.script import ScriptError, load_script
    from wlm.hybrid.teleop import PortUnavailable, TeleopConfig, check_port, run_teleop

    if checkpoint is not None:  # a policy that is not there must not become a WBC stand-in
        load_policy_or_exit(checkpoint, "--checkpoint")
    check_writable(record, "--record")
    check_recording_folder(record_dataset)
    try:
        check_port(host, port)
    except PortUnavailable as exc:
        raise typer.BadParameter(str(exc), param_hint="--port") from None
    events = None
    if script is not None:
        try:
            events = load_script(script)
        except ScriptError as exc:
            raise typer.BadParameter(str(exc), param_hint="--script") from None
    model = watch = recorder = None
    if scene is not None:
        from wlm.experiments.task import teleop_scene

        model, watch = teleop_scene(scene, seed)
    if record_dataset is not None:
        from wlm.experiments.task import teleop_recorder

        recorder = teleop_recorder(record_dataset, scene, seed, mode)
    cfg = TeleopConfig(mode=mode, host=host, port=port, seconds=seconds,
                       checkpoint=checkpoint, seed=seed)
    try:
        summary = run_teleop(cfg, events, record, echo=typer.echo, model=model, watch=watch,
                             recorder=recorder)
    except PortUnavailable as exc:  # taken between the check and the start
        raise typer.BadParameter(str(exc), param_hint="--port") from None
    typer.echo(json.dumps(summary))


@app.command("bc")
def bc_cmd(
    name: str = typer.Option("bc", "--name", help="run folder runs/<name>/"),
    data: list[Path] = typer.Option(None, "--data", help="expert HDF5 from `wlm generate`, or "
                                    "a folder of recorded episodes (--record-dataset; labels "
                                    "recomputed by the WBC where it did not act); repeatable "
                                    "(none: fly the whole-body controller now)"),
    with_expert: bool = typer.Option(False, "--with-expert", help="with recordings only: "
                                     "also fly the whole-body controller now and mix its data in"),
    config: Path = typer.Option(None, "--config", callback=config_file,
                                help="BCRunConfig as .json/.yaml (strict)"),
    epochs: int = typer.Option(None, "--epochs", min=1, max=100_000),
    dagger: int = typer.Option(None, "--dagger", min=0, max=1000,
                               help="DAgger rounds with the WBC expert"),
    expert_steps: int = typer.Option(None, "--expert-steps", min=1, max=1_000_000,
                                     help="steps per world of fresh expert data (no --data)"),
    envs: int = typer.Option(None, "--envs", min=1, max=4096,
                             help="worlds for expert/DAgger rollouts"),
    seed: int = typer.Option(None, "--seed", min=0, max=SEED_MAX),
    randomization: str = typer.Option(None, "--randomization", help=RANDOMIZATION_HELP),
    overrides: list[str] = typer.Option(None, "--set", metavar="KEY=VALUE", help="override a "
                                        "config key, e.g. dagger.rounds=4 (TOML values), "
                                        "repeatable; the flags above apply after it"),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as one JSON object"),
):
    """Behaviour cloning of the actor on expert data (optionally DAgger with the WBC)."""
    from wlm.experiments.bc_cli import run
    from wlm.learning.config import ConfigError
    from wlm.learning.dataset import DatasetError

    from wlm.learning.recording import is_recording

    for path in data or []:
        if path.is_dir() and not is_recording(path):
            raise typer.BadParameter(f"no recorded episodes (episode_*.h5) in {path}",
                                     param_hint="--data")
        if not path.is_dir() and not path.is_file():
            raise typer.BadParameter(f"no dataset at {path}", param_hint="--data")
    check_writable(runs_dir / name, "--runs-dir", folder=True)
    try:
        summary = run(runs_dir / name, config, data or None, fly_expert=with_expert,
                      set_keys=tuple(overrides or ()), epochs=epochs, dagger_rounds=dagger,
                      seed=seed, expert_steps=expert_steps, envs=envs,
                      randomization=_preset(randomization), echo=_echo_err if as_json else typer.echo)
    except (ConfigError, DatasetError, KeyError, ValueError, *_config_read_errors()) as exc:
        typer.echo(f"error: {error_line(exc, config)}", err=True)
        raise typer.Exit(2) from exc
    if as_json:
        typer.echo(json.dumps(summary, default=str))
        return
    fin = summary.get("final", {})
    typer.echo(f"held-out action RMSE: torques {fin.get('heldout_torque_rmse_Nm', float('nan')):.3f}"
               f" Nm, arm targets {fin.get('heldout_arm_rmse_rad', float('nan')):.4f} rad; "
               f"{summary['wall_seconds']:.0f} s; checkpoint {summary['checkpoint']}")


class AlgoName(str, Enum):
    acppo = "acppo"
    ppo = "ppo"


@app.command("train")
def train_cmd(
    name: str = typer.Option("acppo", "--name", help="run folder runs/<name>/"),
    config: Path = typer.Option(None, "--config", callback=config_file,
                                help="TrainConfig as .json/.yaml (strict)"),
    algo: AlgoName = typer.Option(None, "--algo", help="acppo (constraint critic + P3O) or ppo"),
    iterations: int = typer.Option(None, "--iterations", min=0, max=10_000_000),
    init_from: Path = typer.Option(None, "--init-from", help="behaviour-cloning checkpoint"),
    envs: int = typer.Option(None, "--envs", min=1, max=65536),
    seed: int = typer.Option(None, "--seed", min=0, max=SEED_MAX),
    checkpoint_every: int = typer.Option(None, "--checkpoint-every", min=1),
    randomization: str = typer.Option(None, "--randomization", help=RANDOMIZATION_HELP),
    threads: int = typer.Option(None, "--threads", min=0, max=256,
                                help="the cores the run takes, shared among its processes, "
                                     "overriding the config's threads (0: every core; the "
                                     "shipped recipes take one per process, to share the "
                                     "machine with a second run)"),
    processes: int = typer.Option(None, "--processes", min=1, max=64,
                                  help="data-parallel processes, each stepping its share of the "
                                       "worlds (overrides run.processes)"),
    overrides: list[str] = typer.Option(None, "--set", metavar="KEY=VALUE", help="override a "
                                        "config key, e.g. ppo.learning_rate=3e-4 (TOML "
                                        "values), repeatable"),
    resume: bool = typer.Option(False, "--resume", help="continue runs/<name>/ identically"),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir"),
    export_to: Path = typer.Option(None, "--out", "-o", "--export-to", help="also write final.pt "
                                   "as a policy to ship (learning.checkpoint.save_shipped: no "
                                   "optimizer state) and policy.ts here as <path> and "
                                   "<path stem>.ts"),
    as_json: bool = typer.Option(False, "--json", help="print the outcome as one JSON object"),
):
    """AC-PPO (or PPO) finetune on the RL env: TensorBoard, checkpoints, resume, export."""
    import shutil

    from wlm.experiments.train_cli import run
    from wlm.learning.checkpoint import CheckpointMismatchError, save_shipped
    from wlm.learning.config import ConfigError
    from wlm.learning.guarded_env import TrainingDiverged

    if init_from is not None and not init_from.is_file():
        raise typer.BadParameter(f"no checkpoint at {init_from}", param_hint="--init-from")
    if init_from is not None:  # refuse an unreadable file before the run folder is made
        from wlm.learning.checkpoint import read_checkpoint

        try:
            read_checkpoint(init_from)
        except CheckpointMismatchError as exc:
            typer.echo(f"error: {error_line(exc)}", err=True)
            raise typer.Exit(2) from exc
    check_writable(runs_dir / name, "--runs-dir", folder=True)
    check_writable(export_to, "--out")
    try:
        trainer = run(name, runs_dir, resume, echo=_echo_err if as_json else typer.echo,
                      config=config,
                      algo=algo.value if algo else None, iterations=iterations,
                      seed=seed, init_from=init_from, envs=envs,
                      checkpoint_every=checkpoint_every, randomization=_preset(randomization),
                      threads=threads, processes=processes, overrides=tuple(overrides or ()))
    except TrainingDiverged as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from exc
    except (ConfigError, CheckpointMismatchError, FileExistsError, FileNotFoundError,
            *_config_read_errors()) as exc:
        typer.echo(f"error: {error_line(exc, config)}", err=True)
        raise typer.Exit(2) from exc
    out = trainer.run_dir
    say = _echo_err if as_json else typer.echo
    say(f"done: {trainer.alg.iteration} iterations in {trainer.wall_seconds:.0f} s; "
        f"{out / 'final.pt'}, {out / 'policy.ts'}")
    if export_to is not None:
        export_to.parent.mkdir(parents=True, exist_ok=True)
        save_shipped(out / "final.pt", export_to)
        shutil.copyfile(out / "policy.ts", export_to.with_suffix(".ts"))
        say(f"exported to {export_to} and {export_to.with_suffix('.ts')}")
    if as_json:
        typer.echo(json.dumps({"iterations": trainer.alg.iteration,
                               "wall_seconds": trainer.wall_seconds,
                               "checkpoint": str(out / "final.pt"),
                               "policy": str(out / "policy.ts"),
                               "exported": str(export_to) if export_to is not None else None}))


class ExportFormat(str, Enum):
    onnx = "onnx"
    torchscript = "torchscript"


@app.command("export")
def export_cmd(
    fmt: ExportFormat = typer.Option(..., "--format", "-f", help="onnx or torchscript"),
    out: Path = typer.Option(..., "--out", "-o", help="file to write"),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="training checkpoint or "
                                    "TorchScript policy (default: the shipped policy)"),
):
    """Write the deterministic actor (raw obs -> normalised action) for deployment, with the
    action scaling, observation layout and robot spec hash beside the weights."""
    from wlm.learning.checkpoint import save_torchscript
    from wlm.learning.config import to_dict
    from wlm.learning.policy import default_checkpoint
    from wlm.robot_description import DEFAULT_SPEC
    from wlm.sim.layout import ACTION_DIM, OBS_DIM

    source = checkpoint if checkpoint is not None else default_checkpoint()
    if not source.is_file():
        raise typer.BadParameter(f"no policy file at {source}", param_hint="--checkpoint")
    check_writable(out, "--out")
    ctrl = load_policy_or_exit(source, "--checkpoint")
    if fmt is ExportFormat.onnx:
        from wlm.learning.onnx_export import OnnxUnavailableError, export_onnx

        try:
            path = export_onnx(ctrl.policy, out, ctrl.scaling)
        except OnnxUnavailableError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
    else:
        meta = {"obs_dim": OBS_DIM, "action_dim": ACTION_DIM, "spec_hash": DEFAULT_SPEC.hash(),
                "action_scaling": to_dict(ctrl.scaling), "action_units": "normalised"}
        path = save_torchscript(ctrl.policy, out, meta)
    typer.echo(f"exported {source} to {path} ({fmt.value})")


def main() -> None:  # pragma: no cover - console entry
    import sys

    app(args=optional_ray_address(sys.argv[1:]))
