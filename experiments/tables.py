"""Writing result tables: per-episode CSV (or JSON) rows and Markdown summaries."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from wlm.learning.atomic_files import atomic_write_text


def write_csv(path: Path | str, columns: dict[str, np.ndarray]) -> Path:
    """Columns of equal length as CSV rows, written atomically."""
    names = list(columns)
    n = len(next(iter(columns.values())))
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(names)
    for i in range(n):
        w.writerow([_cell(columns[k][i]) for k in names])
    return atomic_write_text(path, text.getvalue())


def write_json_rows(path: Path | str, columns: dict[str, np.ndarray]) -> Path:
    """Columns of equal length as a JSON array of row objects (NaN as null, so that strict
    parsers read it), written atomically."""
    n = len(next(iter(columns.values())))
    rows = [{k: _plain(columns[k][i]) for k in columns} for i in range(n)]
    return atomic_write_text(path, json.dumps(rows, allow_nan=False, indent=1) + "\n")


def _plain(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value if isinstance(value, str) else str(value)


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
