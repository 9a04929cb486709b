"""The `wlm experiment` command group."""

from __future__ import annotations

from pathlib import Path

import typer

experiment_app = typer.Typer(no_args_is_help=True, help="Named experiments and the report.")


@experiment_app.command("run")
def run_cmd(
    name: str = typer.Argument(..., help="a config in experiments/configs/ (without .toml)"),
    out: Path = typer.Option(None, "--out", help="run folder (default experiments/results/<name>)"),
    tiny: bool = typer.Option(False, "--tiny", help="the config's tiny budget (seconds)"),
    repetitions: int = typer.Option(None, "--repetitions", "-n", min=1),
    steps: int = typer.Option(None, "--steps", min=1),
):
    """Run (or resume) a named experiment."""
    from experiments.experiment import available, run_experiment

    if name not in available():
        raise typer.BadParameter(f"no experiment {name!r}; available: {', '.join(available())}")
    run_experiment(name, out, tiny, repetitions, steps, echo=typer.echo)


@experiment_app.command("report")
def report_cmd(results: Path = typer.Option(None, "--results", help="folder of runs")):
    """Gather the latest runs into experiments/results/REPORT.md."""
    from experiments.report import build_report

    try:
        path = build_report(results) if results else build_report()
    except FileNotFoundError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    typer.echo(f"wrote {path}")


@experiment_app.command("list")
def list_cmd():
    """The experiments that have configs."""
    from experiments.experiment import available

    for name in available():
        typer.echo(name)
