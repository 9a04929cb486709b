"""`wlm experiment <name>`: run a named experiment config from experiments/configs/.

Every config may carry a `[tiny]` table of overrides (fewer repetitions, steps, budgets) that
the test suite uses to run it in seconds (`--tiny`).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
RESULTS_DIR = Path(__file__).resolve().parent / "results"


def available() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def load_config(name: str, tiny: bool = False) -> dict:
    path = CONFIG_DIR / f"{name}.toml"
    if not path.is_file():
        raise KeyError(f"no experiment {name!r}; available: {', '.join(available())}")
    with open(path, "rb") as fh:
        config = tomllib.load(fh)
    overrides = config.pop("tiny", {})
    if tiny:
        config.update(overrides)
    config["name"] = name
    return config


def run_experiment(name: str, out: Path | None = None, tiny: bool = False,
                   repetitions: int | None = None, steps: int | None = None,
                   progress: bool = True, echo=print) -> Path:
    config = load_config(name, tiny)
    out = Path(out) if out is not None else RESULTS_DIR / name
    kind = config.get("kind")
    if kind in ("comparison", "robustness"):
        from .comparison import run

        return run(config, out, repetitions, steps, progress=progress, echo=echo)
    if kind == "ablation":
        from .ablation import run

        return run(config, out, progress=progress, echo=echo)
    raise ValueError(f"experiment {name!r} has unknown kind {kind!r}")
