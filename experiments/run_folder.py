"""One folder per experiment run: its config, package versions, finished cells and outputs.

A run is a set of *cells* (one controller under one condition, or one training run); each cell
writes its files atomically and a marker last, so an interrupted experiment resumes by skipping
the cells whose marker exists. A folder refuses to resume under a different config.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import socket
from dataclasses import dataclass
from pathlib import Path

from wlm.learning.atomic_files import atomic_write_text
from wlm.learning.config import jsonable

from .provenance import provenance


class RunFolderError(RuntimeError):
    pass


def package_versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("mujoco", "pin", "placo", "proxsuite", "casadi", "torch", "numpy", "h5py",
                "meshcat"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def hardware() -> dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": str(os.cpu_count()), "host": socket.gethostname(),
            "gpu": "none (CPU only)"}


@dataclass
class RunFolder:
    path: Path
    config: dict

    @classmethod
    def open(cls, path: Path | str, config: dict) -> "RunFolder":
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]
        cfg_file = path / "config.json"
        if cfg_file.exists():
            old = json.loads(cfg_file.read_text())
            if old.get("digest") != digest:
                raise RunFolderError(
                    f"{path} holds a run with another config; use another --out or delete it")
        else:
            # the code commit and policy digests tell the report when a result went stale
            atomic_write_text(cfg_file, json.dumps({"digest": digest, "config": config,
                                                    "versions": package_versions(),
                                                    "hardware": hardware(),
                                                    "provenance": provenance(config)}, indent=2))
        return cls(path, config)

    def cell_done(self, name: str) -> bool:
        return (self.path / "cells" / f"{name}.done").exists()

    def cell_path(self, name: str, suffix: str) -> Path:
        return self.path / "cells" / f"{name}{suffix}"

    def finish_cell(self, name: str, summary: dict) -> None:
        atomic_write_text(self.cell_path(name, ".json"), json.dumps(jsonable(summary), indent=2))
        atomic_write_text(self.cell_path(name, ".done"), "")

    def cell_summary(self, name: str) -> dict:
        return json.loads(self.cell_path(name, ".json").read_text())

    def write(self, relative: str, text: str) -> Path:
        target = self.path / relative
        atomic_write_text(target, text)
        return target
