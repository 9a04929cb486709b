"""Teleoperation commands: their trained ranges, and strict parsing of the page's JSON messages.

A command is what the controllers are trained for (sim.layout's command vector, plus the gripper
opening): forward speed vx [m/s] and yaw rate wz [rad/s] in the yaw frame, the gripper target
position [m] in the arm frame (inside the paper's test box, [0.25 x 0.2 x 0.35] m centred at
[0.25, 0, 0.15] m), the target orientation as the ready pose's grasp orientation turned about
the yaw frame's z axis by `grip_yaw` [rad] and in its own frame by `grip_pitch` (about y, across
the fingers) and `grip_roll` (about z, the approach) [rad], the ranges the tasks command and the
policy was trained on (sim.rollout.OrientationDraws), and the gripper opening in [0, 1] (0
closed).

Range policy for incoming values: a value inside its trained range is taken as is; a value a
little outside (up to `reject_beyond` of the range's half-width past either end, e.g. a
gamepad's overshoot) is clamped to the range; anything further out, any non-number, NaN/inf,
unknown key, or a message that is not a JSON object of a known type is rejected with a
`MessageError` that says why (the server replies with it and logs it; nothing is applied).

Messages (page -> server), JSON objects:
    {"type": "command", "vx": 0.5, "wz": 0.0, "target": [x, y, z], "grip_yaw": 0.0,
     "grip_pitch": 0.0, "grip_roll": 0.0, "gripper": 1.0}   every key but "type" optional
    {"type": "mode", "mode": "policy" | "wbc" | "hybrid"}
    {"type": "reset"}
    {"type": "heartbeat"}
    {"type": "assist", "phase": "approach" | ... | null}   in a task scene: run the scripted
        operator from that phase (null: stop); a command message overrides it
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from wlm.sim.layout import PAPER_VX_RANGE, PAPER_WZ_RANGE, TEST_BOX_CENTER, TEST_BOX_SIZE
from wlm.sim.rollout import OrientationDraws

from .controllers import teleop_modes

_TRAINED = OrientationDraws()  # the hand's turns the policy was trained on
NUMBER_KEYS = ("vx", "wz", "grip_yaw", "grip_pitch", "grip_roll", "gripper")

MAX_MESSAGE_BYTES = 4096


class MessageError(ValueError):
    """A rejected message; str(err) is the reason sent back to the page."""


@dataclass(frozen=True)
class CommandLimits:
    """Command ranges the page may ask for: the paper's (vx up to 2 m/s) and its test box; the
    session narrows vx and wz to what the controller in charge was trained on or can do
    (`narrowed`)."""

    vx: tuple[float, float] = PAPER_VX_RANGE  # [m/s]
    wz: tuple[float, float] = PAPER_WZ_RANGE  # [rad/s]
    box_center: tuple[float, float, float] = TEST_BOX_CENTER  # [m] arm frame
    box_size: tuple[float, float, float] = TEST_BOX_SIZE  # [m] full extents
    grip_yaw: tuple[float, float] = (-math.pi / 2, math.pi / 2)  # [rad]
    grip_pitch: tuple[float, float] = (_TRAINED.low[1], _TRAINED.high[1])  # [rad]
    grip_roll: tuple[float, float] = (_TRAINED.low[2], _TRAINED.high[2])  # [rad]
    gripper: tuple[float, float] = (0.0, 1.0)  # opening
    reject_beyond: float = 0.5  # fraction of a range's half-width clamped rather than rejected

    def narrowed(self, vx: tuple[float, float] | None = None,
                 wz: tuple[float, float] | None = None) -> CommandLimits:
        """These limits cut down to what a controller can do (None: no narrower bound)."""
        def cut(mine, theirs):
            if theirs is None:
                return mine
            lo, hi = max(mine[0], theirs[0]), min(mine[1], theirs[1])
            return (lo, hi) if lo < hi else mine
        return replace(self, vx=cut(self.vx, vx), wz=cut(self.wz, wz))

    def clamp(self, cmd: TeleopCommand) -> TeleopCommand:
        """The command with vx and wz inside these limits."""
        return replace(cmd, vx=float(np.clip(cmd.vx, *self.vx)), wz=float(np.clip(cmd.wz, *self.wz)))

    def target_range(self) -> tuple[np.ndarray, np.ndarray]:
        c, h = np.array(self.box_center), 0.5 * np.array(self.box_size)
        return c - h, c + h

    def as_dict(self) -> dict:
        lo, hi = self.target_range()
        return {"vx": list(self.vx), "wz": list(self.wz),
                "target": [[float(a), float(b)] for a, b in zip(lo, hi)],
                "grip_yaw": list(self.grip_yaw), "grip_pitch": list(self.grip_pitch),
                "grip_roll": list(self.grip_roll), "gripper": list(self.gripper)}


@dataclass(frozen=True)
class TeleopCommand:
    """One complete teleop command (see the module doc for units and frames)."""

    vx: float = 0.0
    wz: float = 0.0
    target: tuple[float, float, float] = TEST_BOX_CENTER
    grip_yaw: float = 0.0
    grip_pitch: float = 0.0
    grip_roll: float = 0.0
    gripper: float = 1.0

    def vector(self, nominal_rotvec: np.ndarray) -> np.ndarray:
        """The world's [8] command: vx, wz, target (arm frame), target rotvec (yaw frame)."""
        own = Rotation.from_euler("xyz", [0.0, self.grip_pitch, self.grip_roll])
        R = Rotation.from_euler("z", self.grip_yaw) * Rotation.from_rotvec(nominal_rotvec) * own
        return np.r_[self.vx, self.wz, self.target, R.as_rotvec()]

    def as_dict(self) -> dict:
        return {"vx": self.vx, "wz": self.wz, "target": list(self.target),
                "grip_yaw": self.grip_yaw, "grip_pitch": self.grip_pitch,
                "grip_roll": self.grip_roll, "gripper": self.gripper}


@dataclass(frozen=True)
class Message:
    type: str
    fields: dict = field(default_factory=dict)  # command: the checked, clamped values


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise MessageError(f"{name} must be finite, got {value}")
    return value


def _in_range(name: str, value, lo: float, hi: float, beyond: float) -> float:
    value = _number(name, value)
    slack = beyond * 0.5 * (hi - lo)
    if value < lo - slack or value > hi + slack:
        raise MessageError(f"{name}={value:g} is out of range [{lo:g}, {hi:g}]")
    return min(max(value, lo), hi)


def check_command_fields(data: dict, limits: CommandLimits) -> dict:
    """Checked and clamped command fields (any subset of the command's keys)."""
    allowed = {*NUMBER_KEYS, "target"}
    unknown = set(data) - allowed
    if unknown:
        raise MessageError(f"unknown command keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    out: dict = {}
    b = limits.reject_beyond
    for key in NUMBER_KEYS:
        if key in data:
            out[key] = _in_range(key, data[key], *getattr(limits, key), b)
    if "target" in data:
        t = data["target"]
        if not isinstance(t, (list, tuple)) or len(t) != 3:
            raise MessageError("target must be a list of 3 numbers [x, y, z] (m, arm frame)")
        lo, hi = limits.target_range()
        out["target"] = tuple(_in_range(f"target[{i}]", t[i], float(lo[i]), float(hi[i]), b)
                              for i in range(3))
    return out


def parse_message(raw, limits: CommandLimits) -> Message:
    """One page message, checked; raises MessageError with the reason when rejected."""
    if isinstance(raw, bytes):
        raise MessageError("binary messages are not accepted; send JSON text")
    if not isinstance(raw, str):
        raise MessageError(f"message must be JSON text, got {type(raw).__name__}")
    if len(raw.encode("utf-8", "replace")) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message longer than {MAX_MESSAGE_BYTES} bytes")
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise MessageError(f"malformed JSON: {exc}") from None
    if not isinstance(data, dict):
        raise MessageError("message must be a JSON object")
    kind = data.get("type")
    rest = {k: v for k, v in data.items() if k != "type"}
    if kind == "command":
        return Message("command", check_command_fields(rest, limits))
    if kind == "mode":
        if set(rest) != {"mode"}:
            raise MessageError('a mode message is {"type": "mode", "mode": ...} and nothing else')
        if rest["mode"] not in teleop_modes():  # the registry's (hybrid.controllers)
            raise MessageError(f"unknown mode {rest['mode']!r}; one of "
                               f"{', '.join(teleop_modes())}")
        return Message("mode", {"mode": rest["mode"]})
    if kind == "assist":
        phase = rest.get("phase", "")
        if set(rest) != {"phase"} or not (phase is None or isinstance(phase, str)):
            raise MessageError('an assist message is {"type": "assist", "phase": name or null} '
                               "and nothing else")
        if phase is not None and not (phase.isidentifier() and len(phase) <= 32):
            raise MessageError(f"assist phase must be a phase name, got {phase[:40]!r}")
        return Message("assist", {"phase": phase})
    if kind in ("reset", "heartbeat"):
        if rest:
            raise MessageError(f"a {kind} message has no other keys, got {sorted(rest)}")
        return Message(kind)
    raise MessageError(f"unknown message type {kind!r}; one of command, mode, reset, heartbeat, "
                       "assist")


def apply_fields(cmd: TeleopCommand, fields: dict) -> TeleopCommand:
    return replace(cmd, **fields)
