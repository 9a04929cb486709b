"""Files replaced whole or not at all: a kill while writing leaves the old file in place.

The temporary file is named after the target and the writing process (`.<name>.<pid>.*.tmp`),
so that a later successful write of the same target removes what a killed writer left behind,
and only that: a temporary file of a process still running is left alone."""

from __future__ import annotations

import glob
import os
import secrets
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` for writers that need a file name (h5py, ONNX): when the
    block succeeds the file is fsynced, renamed over `path` and the folder fsynced (so the
    rename itself survives a power cut); when it fails the temporary file is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # created 0666 less the umask (mkstemp's 0600 would stay on the file once renamed)
    while True:
        tmp = str(path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            break
        except FileExistsError:
            continue
        except OSError as exc:  # named after the file asked for, not the temporary one
            raise type(exc)(exc.errno, exc.strerror, str(path)) from None
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    remove_orphans(path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def remove_orphans(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of `path` that writers no longer running left behind (killed
    mid-write); returns them."""
    path = Path(path)
    stem = f".{path.name}."
    removed = []
    for tmp in path.parent.glob(f"{glob.escape(stem)}*.tmp"):
        pid = tmp.name[len(stem):].split(".", 1)[0]
        if pid.isdigit() and not _running(int(pid)):
            if tmp.is_dir():  # an atomic_dir's
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary folder beside `path` (named as atomic_path's files) for writers of a folder
    of files (a Minari dataset): when the block succeeds its files are fsynced and it is renamed
    to `path`, which must not exist (a folder cannot be swapped for another in one step); when
    it fails, it is removed. Temporary folders of killed writers go as their files do."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_orphans(path)
    # mkdir, not mkdtemp: the folder keeps the umask's permissions once renamed into place
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    tmp.mkdir()
    try:
        yield tmp
        for sub in sorted(tmp.rglob("*")):
            if sub.is_file():
                with open(sub, "rb+") as f:
                    os.fsync(f.fileno())
        os.rename(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> Path:
    """Call `write(file)` on a temporary file beside `path`, then rename it over `path`
    (atomic_path)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            write(f)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))
