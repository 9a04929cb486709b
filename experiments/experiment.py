"""`wlm experiment <name>`: run a named experiment config from experiments/configs/.

Every config may carry a `[tiny]` table of overrides (fewer repetitions, steps, budgets) that
the test suite uses to run it in seconds (`--tiny`).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from .experiment_paths import CONFIG_DIR, RESULTS_DIR


# every key an experiment kind reads; anything else in its TOML is a typo, refused up front
_CONTROLLER_KEYS = {"label", "controller", "checkpoint"}
_KEYS: dict[str, tuple[set[str], str | None, set[str]]] = {  # kind: (keys, list key, its keys)
    "comparison": ({"kind", "repetitions", "steps", "seed", "disturbances", "controllers",
                    "episodes_per_shard", "orientations"}, "controllers", _CONTROLLER_KEYS),
    "robustness": ({"kind", "repetitions", "steps", "seed", "disturbances", "controllers",
                    "episodes_per_shard"}, "controllers", _CONTROLLER_KEYS),
    "tasks": ({"kind", "episodes", "seed", "episodes_per_shard", "tasks", "controllers",
               "filmstrip_controller", "disturbances"}, "controllers", _CONTROLLER_KEYS),
    "ablation": ({"kind", "seeds", "iterations", "checkpoint_every", "n_envs", "bc_checkpoint",
                  "finetune_config", "scratch_config", "eval_repetitions", "eval_steps", "variants"}, "variants",
                 {"label", "algo", "curriculum", "from_bc"}),
}


def check_keys(name: str, config: dict) -> None:
    """A clear error for an unknown kind or a key its kind does not read."""
    kind = config.get("kind")
    if kind not in _KEYS:
        raise ValueError(f"experiment {name!r} has unknown kind {kind!r}; one of "
                         f"{', '.join(_KEYS)}")
    keys, list_key, item_keys = _KEYS[kind]
    unknown = sorted(set(config) - keys - {"name", "tiny"})
    if unknown:
        raise ValueError(f"experiment {name!r}: unknown key(s) {unknown} for kind {kind!r}; "
                         f"known: {', '.join(sorted(keys))}")
    for k, item in enumerate(config.get(list_key) or []):
        bad = sorted(set(item) - item_keys)
        if bad:
            raise ValueError(f"experiment {name!r}: [[{list_key}]] entry {k + 1} has unknown "
                             f"key(s) {bad}; known: {', '.join(sorted(item_keys))}")


def available() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def load_config(name: str, tiny: bool = False) -> dict:
    path = CONFIG_DIR / f"{name}.toml"
    if not path.is_file():
        raise KeyError(f"no experiment {name!r}; available: {', '.join(available())}")
    with open(path, "rb") as fh:
        config = tomllib.load(fh)
    overrides = config.pop("tiny", {})
    check_keys(name, {**config, **overrides})
    if tiny:
        config.update(overrides)
    config["name"] = name
    return config


def run_experiment(name: str, out: Path | None = None, tiny: bool = False,
                   repetitions: int | None = None, steps: int | None = None,
                   progress: bool = True, echo=print, seed: int | None = None,
                   backend=None) -> Path:
    """Run (or resume) the named experiment into `out`; `seed` replaces the config's seed (an
    ablation's list of seeds becomes that one seed), which makes it another run (another
    folder). `backend` (experiments.shards.Backend) says where the shards of its cells run."""
    from .shards import Backend

    backend = backend or Backend()
    config = load_config(name, tiny)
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
