"""`wlm bc` glue: the whole-body controller as the expert of `learning.bc_pipeline`."""

from __future__ import annotations

from pathlib import Path

from learning.bc_pipeline import BCRunConfig, cli_overrides, run_behaviour_cloning
from learning.config import read_config_file


def wbc_expert(n_envs: int):
    """A batch of whole-body controllers (sim.protocol.Controller)."""
    from wbc.batched import BatchedWbc

    return BatchedWbc(n_envs)


def run(out_dir: Path, config: Path | None = None, data: Path | None = None, echo=print,
        **overrides) -> dict:
    cfg = BCRunConfig.from_dict(read_config_file(config)) if config else BCRunConfig()
    cfg = cli_overrides(cfg, **overrides)
    return run_behaviour_cloning(cfg, out_dir, expert_factory=wbc_expert, data_path=data,
                                 progress=True, echo=echo)
