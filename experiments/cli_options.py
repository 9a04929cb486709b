"""Options and checks that several `wlm` commands share: where their shards run (--workers,
--ray), seeds, and whether an output path can be written."""

from __future__ import annotations

import os
from pathlib import Path

import typer

SEED_MAX = 2**63 - 1  # seeds reach numpy's generators as int64



def ray_option():
    return typer.Option(None, "--ray", metavar="[ADDRESS]",
                        help="run the shards on Ray: no address starts one on this machine's "
                        "cores (--workers of them); ADDRESS joins a cluster (e.g. "
                        "127.0.0.1:6379 after `ray start --head`); needs the cluster extra")


def workers_option():
    return typer.Option(0, "--workers", min=0, max=4096,
                        help="processes (or Ray CPUs) that run shards side by side (0: every core)")


def backend_or_exit(workers: int, ray: str | None):
    """The experiments.shards.Backend the options name; a clear error if Ray is missing."""
    from wlm.experiments.shards import RAY_HINT, Backend

    if ray is not None:
        try:
            import ray as _  # noqa: F401
        except ImportError:
            raise typer.BadParameter(f"Ray is not installed: {RAY_HINT}",
                                     param_hint="--ray") from None
    return Backend(workers=workers or None, ray=ray)


def optional_ray_address(args: list[str]) -> list[str]:
    """`--ray` given without an address (last, or followed by another option) means a local Ray."""
    from wlm.experiments.shards import LOCAL_RAY

    out = []
    for i, arg in enumerate(args):
        out.append(arg)
        if arg == "--ray" and (i + 1 == len(args) or args[i + 1].startswith("-")):
            out.append(LOCAL_RAY)
    return out


def check_writable(path: Path | None, hint: str, folder: bool = False) -> None:
    """A usage error unless `path` can be created or replaced (checked before any work)."""
    if path is None:
        return
    if not folder and path.is_dir():
        raise typer.BadParameter(f"{path} is a folder; give a file name", param_hint=hint)
    if folder and path.exists() and not path.is_dir():
        raise typer.BadParameter(f"{path} is a file; give a folder", param_hint=hint)
    parent = path.resolve() if folder and path.is_dir() else path.resolve().parent
    while not parent.exists():  # the first folder that exists must take the new file or folders
        parent = parent.parent
    if not parent.is_dir():
        raise typer.BadParameter(f"cannot write {path}: {parent} is a file, not a folder",
                                 param_hint=hint)
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise typer.BadParameter(f"cannot write {path}: no write permission under {parent}",
                                 param_hint=hint)
