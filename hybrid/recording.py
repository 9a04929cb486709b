"""A viewer recording that streams to disk: memory stays constant however long the run.

Each drawn change becomes a keyframe record of 24 bytes (frame, track, up to four float32
values) appended to a temporary file; a track writes a key only when its value changes (with a
key holding the old value the frame before, so that the replay does not interpolate across a
pause). `html_command()` reads the file once and writes the keyframes as meshcat's
`set_animation` command, msgpack-encoded with numpy (meshcat's pure-Python encoder and its
per-key Python objects took about 460 KB/s of memory and 15 s to save ten minutes).

Size: at most ~108 KB of disk per second of sim time (30 moving bodies x position, quaternion
and scale at 50 fps), so the default cap of `max_seconds` = 300 s is at most ~32 MB on disk and
~60 MB of replay HTML; past the cap the recording stops (the replay holds the first
`max_seconds`) and says so once.
"""

from __future__ import annotations

import logging
import struct
import tempfile

import numpy as np

log = logging.getLogger("wlm.hybrid.recording")

RECORD = np.dtype([("frame", "<u4"), ("track", "<u2"), ("n", "<u2"), ("v", "<f4", 4)])
JSTYPE_WIDTH = {"vector3": 3, "quaternion": 4, "boolean": 1}


class StreamingRecording:
    """Keyframes per (meshcat path, property) track, streamed to a temporary file."""

    def __init__(self, fps: int = 50, max_seconds: float | None = 300.0):
        self.fps = fps
        self.max_frames = None if max_seconds is None else int(round(max_seconds * fps))
        self.tracks: dict[tuple[str, str], int] = {}
        self.meta: list[tuple[str, str, str]] = []  # (path, property, jstype) per track
        self._last: list[tuple | None] = []  # (frame, values) of the last key per track
        self._file = tempfile.TemporaryFile(prefix="wlm-record-")
        self._pending: list[tuple] = []
        self.frames = 0
        self.truncated = False

    def key(self, path: str, prop: str, jstype: str, values, frame: int) -> None:
        """The value of a track at `frame` (values: a sequence, or a bool for "boolean")."""
        if self.max_frames is not None and frame >= self.max_frames:
            if not self.truncated:
                self.truncated = True
                log.warning("recording stopped after %d frames (%.0f s): the replay holds the "
                            "first %.0f s", self.max_frames, self.max_frames / self.fps,
                            self.max_frames / self.fps)
            return
        vals = (float(bool(values)),) if jstype == "boolean" else tuple(
            float(x) for x in np.asarray(values, np.float32))
        k = self.tracks.get((path, prop))
        if k is None:
            k = self.tracks[(path, prop)] = len(self.meta)
            self.meta.append((path, prop, jstype))
            self._last.append(None)
        last = self._last[k]
        if last is not None and last[1] == vals:
            return
        if last is not None and last[0] < frame - 1:  # held still until the frame before
            self._pending.append((frame - 1, k, len(vals), _pad(last[1])))
        self._pending.append((frame, k, len(vals), _pad(vals)))
        self._last[k] = (frame, vals)

    def end_frame(self, frame: int) -> None:
        """Flush the frame's keys to disk."""
        if self.max_frames is None or frame < self.max_frames:
            self.frames = max(self.frames, frame + 1)
        if self._pending:
            np.array(self._pending, dtype=RECORD).tofile(self._file)
            self._pending.clear()

    def close(self) -> None:
        self._file.close()

    # ---- the replay ----------------------------------------------------------------------------
    def set_animation_bytes(self, repetitions: int = 1, play: bool = True) -> bytes:
        """meshcat's `set_animation` command (what `SetAnimation(...).lower()` would pack) for
        every track, one clip per path."""
        if self._pending:
            self.end_frame(self.frames - 1)
        self._file.flush()
        self._file.seek(0)
        rec = np.fromfile(self._file, dtype=RECORD)
        self._file.seek(0, 2)
        last_frame = max(self.frames - 1, 0)
        # every track holds its last value to the end (the replay's length is the recording's)
        tail = [(last_frame, k, len(x[1]), _pad(x[1])) for k, x in enumerate(self._last)
                if x is not None and x[0] < last_frame]
        if tail:
            rec = np.concatenate([rec, np.array(tail, dtype=RECORD)])
        # records come in frame order: a stable sort by track keeps each track's in time order
        # (the tail's last frame is the latest of all)
        rec = rec[np.argsort(rec["track"], kind="stable")]
        bounds = np.searchsorted(rec["track"], np.arange(len(self.meta) + 1))
        by_path: dict[str, list[int]] = {}
        for k, (path, _, _) in enumerate(self.meta):
            by_path.setdefault(path, []).append(k)
        out = [_map_header(4), _str("type"), _str("set_animation"), _str("animations"),
               _array_header(len(by_path))]
        for path, ks in by_path.items():
            out += [_map_header(2), _str("path"), _str(path), _str("clip"), _map_header(3),
                    _str("fps"), _uint(self.fps), _str("name"), _str("default"),
                    _str("tracks"), _array_header(len(ks))]
            for k in ks:
                _, prop, jstype = self.meta[k]
                keys = rec[bounds[k]:bounds[k + 1]]
                out += [_map_header(3), _str("name"), _str("." + prop), _str("type"),
                        _str(jstype), _str("keys"), _array_header(len(keys)),
                        _keys(keys, jstype)]
        out += [_str("options"), _map_header(2), _str("play"), _bool(play), _str("repetitions"),
                _uint(repetitions), _str("path"), _str("")]
        return b"".join(out)


def _pad(vals: tuple) -> tuple:
    return tuple(vals) + (0.0,) * (4 - len(vals))


# ---- a little msgpack: what the command needs, the keys vectorised --------------------------
def _map_header(n: int) -> bytes:
    return bytes([0x80 | n]) if n < 16 else b"\xde" + struct.pack(">H", n)


def _array_header(n: int) -> bytes:
    if n < 16:
        return bytes([0x90 | n])
    return b"\xdc" + struct.pack(">H", n) if n < 2**16 else b"\xdd" + struct.pack(">I", n)


def _str(s: str) -> bytes:
    b = s.encode()
    if len(b) < 32:
        return bytes([0xA0 | len(b)]) + b
    return (b"\xd9" + bytes([len(b)]) if len(b) < 256 else b"\xda" + struct.pack(">H", len(b))) + b


def _uint(n: int) -> bytes:
    return bytes([n]) if n < 128 else b"\xce" + struct.pack(">I", n)


def _bool(b: bool) -> bytes:
    return b"\xc3" if b else b"\xc2"


def _keys(keys: np.ndarray, jstype: str) -> bytes:
    """{"time": frame, "value": ...} per key: fixmap 2, "time" as uint32, the value as an array
    of float32 (a bool for "boolean")."""
    n, width = len(keys), JSTYPE_WIDTH[jstype]
    fields = [("map", "u1"), ("time_key", "S5"), ("time_tag", "u1"), ("time", ">u4"),
              ("value_key", "S6")]
    if jstype == "boolean":
        fields.append(("flag", "u1"))
    else:
        fields.append(("arr", "u1"))
        for i in range(width):
            fields += [(f"tag{i}", "u1"), (f"v{i}", ">f4")]
    out = np.zeros(n, dtype=np.dtype(fields))
    out["map"] = 0x82
    out["time_key"] = b"\xa4time"
    out["time_tag"] = 0xCE
    out["time"] = keys["frame"]
    out["value_key"] = b"\xa5value"
    if jstype == "boolean":
        out["flag"] = np.where(keys["v"][:, 0] > 0.5, 0xC3, 0xC2)
    else:
        out["arr"] = 0x90 | width
        for i in range(width):
            out[f"tag{i}"] = 0xCA
            out[f"v{i}"] = keys["v"][:, i]
    return out.tobytes()
