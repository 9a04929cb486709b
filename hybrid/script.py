"""Scripted teleop: a timed command stream read from a file and replayed against sim time.

Two formats, chosen by the file's extension:

- JSON lines (`.jsonl`, `.json`): one object per line, `{"t": 1.5, "vx": 0.5, "target":
  [0.3, 0.0, 0.2], "mode": "hybrid"}`; blank lines and lines starting with `#` are skipped.
- CSV (`.csv`): a header naming any of `t, vx, wz, x, y, z, grip_yaw, grip_pitch, grip_roll,
  gripper, mode, reset`;
  empty cells leave that value unchanged.

`t` [s] is simulated time since the start of the run (a reset does not restart it). Every other key is a command
field of hybrid.commands (checked and clamped the same way as the page's messages), plus `mode`
(policy | wbc | hybrid) and `reset` (true). Events must come in non-decreasing time. An event sets
the values it names and keeps the others: the command is piecewise constant.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from .commands import NUMBER_KEYS, CommandLimits, MessageError, check_command_fields
from .controllers import teleop_modes


class ScriptError(ValueError):
    """A script file that cannot be replayed; the message names the line."""


@dataclass(frozen=True)
class ScriptEvent:
    t: float  # [s] sim time
    fields: dict = field(default_factory=dict)  # checked command fields
    mode: str | None = None
    reset: bool = False


def _event(data: dict, where: str, limits: CommandLimits) -> ScriptEvent:
    data = dict(data)
    if "t" not in data:
        raise ScriptError(f"{where}: every event needs a time 't' [s]")
    t = data.pop("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
        raise ScriptError(f"{where}: t must be a finite number >= 0, got {t!r}")
    mode = data.pop("mode", None)
    if mode is not None and mode not in teleop_modes():
        raise ScriptError(f"{where}: unknown mode {mode!r}; one of {', '.join(teleop_modes())}")
    reset = data.pop("reset", False)
    if not isinstance(reset, bool):
        raise ScriptError(f"{where}: reset must be true or false")
    try:
        fields = check_command_fields(data, limits)
    except MessageError as exc:
        raise ScriptError(f"{where}: {exc}") from None
    return ScriptEvent(float(t), fields, mode, reset)


def _jsonl(text: str, path: Path, limits: CommandLimits) -> list[ScriptEvent]:
    events = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            data = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ScriptError(f"{path}:{n}: malformed JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ScriptError(f"{path}:{n}: each line must be a JSON object")
        events.append(_event(data, f"{path}:{n}", limits))
    return events


def _csv(text: str, path: Path, limits: CommandLimits) -> list[ScriptEvent]:
    rows = csv.DictReader(line for line in text.splitlines()
                          if line.strip() and not line.lstrip().startswith("#"))
    known = {"t", *NUMBER_KEYS, "x", "y", "z", "mode", "reset"}
    unknown = set(rows.fieldnames or ()) - known
    if unknown or "t" not in (rows.fieldnames or ()):
        raise ScriptError(f"{path}: the CSV header must name t and any of {sorted(known - {'t'})}; "
                          f"unknown columns {sorted(unknown)}")
    events = []
    for n, row in enumerate(rows, 2):
        where = f"{path}:{n}"
        data: dict = {}
        try:
            for key in ("t", *NUMBER_KEYS):
                if (row.get(key) or "").strip():
                    data[key] = float(row[key])
            xyz = [(row.get(k) or "").strip() for k in ("x", "y", "z")]
            if any(xyz):
                if not all(xyz):
                    raise ScriptError(f"{where}: give x, y and z together")
                data["target"] = [float(v) for v in xyz]
        except ValueError as exc:
            raise ScriptError(f"{where}: {exc}") from None
        if (row.get("mode") or "").strip():
            data["mode"] = row["mode"].strip()
        if (row.get("reset") or "").strip():
            data["reset"] = row["reset"].strip().lower() in ("1", "true", "yes")
        events.append(_event(data, where, limits))
    return events


def load_script(path: str | Path, limits: CommandLimits | None = None) -> list[ScriptEvent]:
    """Parse and check a script file (JSON lines or CSV); raises ScriptError."""
    path = Path(path)
    limits = limits or CommandLimits()
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScriptError(f"cannot read the script {path}: {exc}") from None
    except UnicodeDecodeError:
        raise ScriptError(f"{path}: not a text file (JSON lines or CSV in UTF-8)") from None
    events = _csv(text, path, limits) if path.suffix.lower() == ".csv" else _jsonl(text, path, limits)
    if not events:
        raise ScriptError(f"{path}: no events")
    for a, b in zip(events, events[1:]):
        if b.t < a.t:
            raise ScriptError(f"{path}: events must come in time order ({b.t} s after {a.t} s)")
    return events


class ScriptPlayer:
    """Hands out the events that are due at a given sim time, once each."""

    def __init__(self, events: list[ScriptEvent]):
        self.events = list(events)
        self.next = 0

    def due(self, t: float) -> list[ScriptEvent]:
        out = []
        while self.next < len(self.events) and self.events[self.next].t <= t + 1e-9:
            out.append(self.events[self.next])
            self.next += 1
        return out

    @property
    def done(self) -> bool:
        return self.next >= len(self.events)

    @property
    def duration(self) -> float:
        return self.events[-1].t if self.events else 0.0
