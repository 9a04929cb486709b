"""Where experiments find their configs, write their results and read the paths they name."""

from __future__ import annotations

import dataclasses
from pathlib import Path

# the folder the `wlm` package's subpackages sit in: a checkout's root, or the installed package
PACKAGE_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = PACKAGE_ROOT / "experiments" / "configs"
# under the working directory, never inside an installed package: from a checkout's root, the
# committed experiments/results/
RESULTS_DIR = Path("experiments") / "results"


def repository_path(path: str | Path) -> Path:
    """A config's relative path (e.g. learning/policies/default.pt) is the package's (a
    checkout's root or the installed package), from wherever `wlm experiment` is started."""
    p = Path(path)
    return p if p.is_absolute() else PACKAGE_ROOT / p


def found_path(path: str | Path) -> str:
    """A path a config or option names (e.g. a config's `run.init_from`) as given where it exists
    from the working directory, else the package's when that exists there (a training config
    names the shipped files, and may be run from anywhere); unchanged otherwise, so the error
    names it."""
    p = Path(path)
    if p.exists() or p.is_absolute() or not repository_path(p).exists():
        return str(path)
    return str(repository_path(p))


def found_streams(streams):
    """A task-stream config (sim.rollout.TaskStreams, or None) whose library path is
    `found_path`'s: the shipped library wherever a recipe names it from."""
    return None if streams is None else dataclasses.replace(streams, path=found_path(streams.path))
