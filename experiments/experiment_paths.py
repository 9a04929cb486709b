"""Where experiments find their configs, write their results and read the paths they name."""

from __future__ import annotations

from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPOSITORY / "experiments" / "configs"
RESULTS_DIR = REPOSITORY / "experiments" / "results"


def repository_path(path: str | Path) -> Path:
    """A config's relative path (e.g. learning/policies/default.pt) is the repository's, from
    wherever `wlm experiment` is started."""
    p = Path(path)
    return p if p.is_absolute() else REPOSITORY / p


def found_path(path: str | Path) -> str:
    """A path a config names (e.g. its `run.init_from`) as given where it exists from the
    working directory, else the repository's when that exists there (a training config names
    repository paths, and may be run from anywhere); unchanged otherwise, so the error names it."""
    p = Path(path)
    if p.exists() or p.is_absolute() or not repository_path(p).exists():
        return str(path)
    return str(repository_path(p))
