"""`wlm experiment report`: one Markdown page from the latest run of every experiment."""

from __future__ import annotations

import json
from pathlib import Path

from wlm.learning.atomic_files import atomic_write_text

from .experiment import load_config
from .experiment_paths import RESULTS_DIR
from .provenance import Staleness, staleness
from .run_folder import hardware, package_versions


def _is_run_folder(path: Path) -> bool:
    """A `wlm experiment` run folder (a training run's folder, e.g. results/scratch, also holds a
    config.json, of another kind)."""
    try:
        return "config" in json.loads((path / "config.json").read_text())
    except (OSError, ValueError):
        return False


def _command(folder: Path, cfg: dict) -> str:
    """The command that reproduces (or resumes) the run in `folder`."""
    name = cfg.get("name", folder.name)
    command = f"wlm experiment {name}"
    try:  # a run with another count than its config's names it, and its folder
        default = load_config(name)
        for key in ("repetitions", "episodes"):
            if key in cfg and cfg[key] != default.get(key):
                command += f" -n {cfg[key]} -o experiments/results/{folder.name}"
    except (KeyError, ValueError):
        pass
    return command


def provenance_line(state: Staleness) -> str:
    """One line under a section's heading: what it was made with, and STALE when that changed."""
    rec = state.record or {}
    made = []
    if rec.get("code_commit"):
        made.append(f"code {rec['code_commit'][:10]}" + (" (uncommitted edits)"
                                                         if rec.get("code_dirty") else ""))
    made += [f"{Path(p).name} {d}" for p, d in sorted((rec.get("policy_digests") or {}).items())]
    made_with = ("Made with " + ", ".join(made)
                 + (" (reconstructed from git history)" if rec.get("reconstructed") else "")
                 + ". ") if made else ""
    if state.status == "stale":
        return f"**STALE**: {made_with}Since then: {'; '.join(state.reasons)}."
    if state.status == "unknown":
        return f"Staleness unknown: {made_with}{'; '.join(state.reasons)}."
    return f"{made_with}Current: nothing it depends on changed since."


def _section(folder: Path) -> list[str]:
    meta = json.loads((folder / "config.json").read_text())
    cfg = meta["config"]
    lines = [f"## {cfg.get('name', folder.name)} ({cfg.get('kind')})", ""]
    lines += [provenance_line(staleness(folder)), ""]
    budget = {k: cfg[k] for k in ("repetitions", "episodes", "steps", "seed", "seeds",
                                  "iterations", "n_envs", "bc_epochs") if k in cfg}
    lines.append("Settings: " + ", ".join(f"{k} = {v}" for k, v in budget.items()))
    lines.append("")
    command = _command(folder, cfg)
    lines.append(f"Reproduce: `{command}`"
                 + (f" (config `experiments/configs/{cfg['name']}.toml`)" if "name" in cfg else ""))
    lines.append("")
    if (folder / "summary.md").exists():
        lines.append((folder / "summary.md").read_text().strip())
        lines.append("")
    for png in sorted(folder.glob("*.png")):
        lines.append(f"![{png.stem}]({folder.name}/{png.name})")
        lines.append("")
    return lines


def build_report(results: Path = RESULTS_DIR, out: Path | None = None) -> Path:
    folders = sorted(p for p in results.iterdir() if _is_run_folder(p)) if results.exists() else []
    if not folders:
        raise FileNotFoundError(f"no experiment runs under {results}; run `wlm experiment <name>` first")
    hw, versions = hardware(), package_versions()
    lines = ["# Experiment report", "",
             f"Hardware: {hw['cpu']}, {hw['cores']} cores, {hw['gpu']}.",
             "Packages: " + ", ".join(f"{k} {v}" for k, v in versions.items()) + ".", ""]
    notes = results / "NOTES.md"
    if notes.exists():
        lines += [notes.read_text().strip(), ""]
    unfinished = [f for f in folders if not (f / "summary.md").exists()]
    for folder in folders:
        if folder not in unfinished:
            lines += _section(folder)
    if unfinished:  # a run still going (or stopped, to resume) has no figures to report yet
        lines += ["## Runs in progress", ""]
        for f in unfinished:
            cfg = json.loads((f / "config.json").read_text())["config"]
            lines.append(f"- `{f.name}`: {len(list((f / 'cells').glob('*.done')))} cells done; "
                         f"`{_command(f, cfg)}` resumes it")
        lines.append("")
    out = out or results / "REPORT.md"
    atomic_write_text(out, "\n".join(lines) + "\n")
    return out
