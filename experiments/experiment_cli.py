"""`wlm experiment <name>`: run a named experiment; `report` and `list` are reserved names."""

from __future__ import annotations

from pathlib import Path

import typer

from wlm.experiments.cli_options import (SEED_MAX, backend_or_exit, check_writable, ray_option,
                                         workers_option)


def experiment(
    name: str = typer.Argument(..., help="a config in experiments/configs/, or 'report' / 'stale' / 'list'"),
    out: Path = typer.Option(None, "--out", "-o", help="run folder (default "
                             "experiments/results/<name> in the working directory)"),
    tiny: bool = typer.Option(False, "--tiny", help="the config's tiny budget (seconds)"),
    episodes: int = typer.Option(None, "--episodes", "-n", min=1,
                                 help="episodes (one world each) per case (default: the config's)"),
    repetitions: int = typer.Option(None, "--repetitions", min=1, hidden=True,
                                    help="deprecated spelling of -n/--episodes"),
    steps: int = typer.Option(None, "--steps", min=1),
    seed: int = typer.Option(None, "--seed", min=0, max=SEED_MAX,
                             help="replaces the config's seed(s): another run, in another --out"),
    results: Path = typer.Option(None, "--results", help="report, stale: folder of runs to gather"),
    overrides: list[str] = typer.Option(None, "--set", metavar="KEY=VALUE",
                                        help="override a config key (dotted: controllers.0."
                                        "checkpoint=...; TOML values), repeatable: another run, "
                                        "in another --out"),
    workers: int = workers_option(),
    ray: str = ray_option(),
):
    """Run (or resume) a named experiment; `report` gathers the runs into one Markdown page,
    `stale` lists the result folders whose code or policy changed since they were made."""
    from wlm.experiments.experiment import available, run_experiment

    if repetitions is not None:
        typer.echo("warning: --repetitions is deprecated; use -n/--episodes", err=True)
        episodes = repetitions

    if name == "list":
        for n in available():
            typer.echo(n)
        return
    if name == "stale":  # a report, not a gate: exit 0 whatever it finds
        from wlm.experiments.experiment_paths import RESULTS_DIR
        from wlm.experiments.provenance import stale_report

        found = stale_report(results or RESULTS_DIR)
        for folder, state in found:
            typer.echo(f"{folder.name}: {state.line()}")
        counts = {s: sum(st.status == s for _, st in found) for s in ("stale", "unknown")}
        typer.echo(f"{len(found)} result folders: {counts['stale']} stale, "
                   f"{counts['unknown']} unknown")
        return
    if name == "report":
        from wlm.experiments.report import build_report

        try:
            path = build_report(results) if results else build_report()
        except FileNotFoundError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
        typer.echo(f"wrote {path}")
        return
    if out is not None:
        check_writable(out, "--out", folder=True)
    if name not in available():
        raise typer.BadParameter(f"no experiment {name!r}; available: {', '.join(available())}, "
                                 "report, list", param_hint="NAME")
    from wlm.experiments.run_folder import RunFolderError
    from wlm.experiments.shards import ShardStoreError

    from wlm.experiments.experiment import load_config
    from wlm.learning.config import ConfigError

    try:  # a bad key or value stops here, before any work
        load_config(name, tiny, tuple(overrides or ()))
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    backend = backend_or_exit(workers, ray)
    try:
        run_experiment(name, out, tiny, episodes, steps, echo=typer.echo, seed=seed,
                       backend=backend, overrides=tuple(overrides or ()))
    except RunFolderError as exc:
        raise typer.BadParameter(str(exc), param_hint="--out") from None
    except ShardStoreError as exc:  # a cell's resume folder of another job, or corrupt
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except ValueError as exc:  # a config the experiment cannot run (unknown key, kind, name)
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
