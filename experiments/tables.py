"""Writing result tables: per-episode CSV rows and Markdown summaries."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np


def write_csv(path: Path | str, columns: dict[str, np.ndarray]) -> Path:
    """Columns of equal length as CSV rows, written atomically."""
    path = Path(path)
    names = list(columns)
    n = len(next(iter(columns.values())))
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow([_cell(columns[k][i]) for k in names])
    os.replace(tmp, path)
    return path


def _cell(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    return str(value)


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(out)
