"""`wlm experiment <name>`: run a named experiment config from experiments/configs/.

Every config may carry a `[tiny]` table of overrides (fewer repetitions, steps, budgets) that
the test suite uses to run it in seconds (`--tiny`).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from wlm.learning.config import apply_overrides

from .experiment_config import typed
from .experiment_paths import CONFIG_DIR, RESULTS_DIR


def check_keys(name: str, config: dict) -> None:
    """A clear error for an unknown kind, a key its kind does not read, a bad value or an
    unregistered name (experiments.experiment_config)."""
    typed(name, {**config, "name": name})


def available() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def load_config(name: str, tiny: bool = False, overrides: tuple[str, ...] = ()) -> dict:
    """The named config as its run folder records it: the TOML's keys, its `[tiny]` table
    when `tiny`, then each `--set key.sub=value` of `overrides`; checked as its kind's typed
    config (`experiment_typed` returns that)."""
    path = CONFIG_DIR / f"{name}.toml"
    if not path.is_file():
        raise KeyError(f"no experiment {name!r}; available: {', '.join(available())}")
    with open(path, "rb") as fh:
        config = tomllib.load(fh)
    small = config.pop("tiny", {})
    check_keys(name, {**config, **small})
    if tiny:
        config.update(small)
    if overrides:
        config = apply_overrides(config, overrides)
        check_keys(name, config)
    config["name"] = name
    return config


def experiment_typed(name: str, tiny: bool = False, overrides: tuple[str, ...] = ()):
    """The named experiment's typed config (experiments.experiment_config.KINDS)."""
    return typed(name, load_config(name, tiny, overrides))


def run_experiment(name: str, out: Path | None = None, tiny: bool = False,
                   repetitions: int | None = None, steps: int | None = None,
                   progress: bool = True, echo=print, seed: int | None = None,
                   backend=None, overrides: tuple[str, ...] = ()) -> Path:
    """Run (or resume) the named experiment into `out`; `seed` replaces the config's seed (an
    ablation's list of seeds becomes that one seed), which makes it another run (another
    folder); so does any `--set key.sub=value` of `overrides`. `backend`
    (experiments.shards.Backend) says where the shards of its cells run."""
    from .shards import Backend

    backend = backend or Backend()
    config = load_config(name, tiny, overrides)
    if seed is not None:
        config["seeds" if "seeds" in config else "seed"] = [seed] if "seeds" in config else seed
    out = Path(out) if out is not None else RESULTS_DIR / name
    kind = config.get("kind")
    if kind in ("comparison", "robustness"):
        from .comparison import run

        return run(config, out, repetitions, steps, progress=progress, echo=echo, backend=backend)
    if kind == "tasks":
        from .task_table import run

        return run(config, out, progress=progress, echo=echo, backend=backend,
                   episodes=repetitions)
    if kind == "ablation":
        from .ablation import run

        return run(config, out, progress=progress, echo=echo, backend=backend)
    raise ValueError(f"experiment {name!r} has unknown kind {kind!r}")  # check_keys stops it first
