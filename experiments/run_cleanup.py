"""A run folder made by a command that then failed its checks goes again: `runs/<name>/` holding
only a config would read as a run."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def removed_if_refused(folder: Path) -> Iterator[None]:
    """Remove `folder` when the block fails, if the block made it and no checkpoint (*.pt) was
    written there yet (a failure after real work keeps what it did)."""
    folder = Path(folder)
    existed = folder.exists()
    try:
        yield
    except BaseException:
        if not existed and folder.is_dir() and not any(folder.rglob("*.pt")):
            shutil.rmtree(folder, ignore_errors=True)
        raise
