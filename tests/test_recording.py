"""The teleop recording streams to disk: the replay command it writes means what meshcat's own
Animation would (the same value on every frame of every track), resident memory stays flat over
a recorded teleop run and SIGTERM still ends it quickly with the replay saved."""

import numpy as np
import umsgpack
from meshcat.animation import Animation
from meshcat.commands import SetAnimation

from wlm.hybrid.recording import StreamingRecording
from support import record_replay


def _held(keys, frames):
    """The value of a track on each frame: the last key at or before it (meshcat interpolates
    between keys; with a key on both sides of every change that is the same)."""
    out, k = [], 0
    for f in range(frames):
        while k + 1 < len(keys) and keys[k + 1]["time"] <= f:
            k += 1
        out.append(keys[k]["value"])
    return out


def test_the_streamed_replay_is_meshcats_animation_of_the_same_frames():
    rng = np.random.default_rng(1)
    frames = 60
    ours, theirs = StreamingRecording(fps=50, max_seconds=None), Animation(default_framerate=50)
    moving = np.cumsum(rng.normal(size=(frames, 3)), 0)
    for f in range(frames):
        still = f < 20 or f > 40  # a pause, then motion, then a pause: no drift across them
        values = {("/meshcat/robot/arm", "position", "vector3"): moving[20 if f < 20 else min(f, 40)],
                  ("/meshcat/robot/base", "quaternion", "quaternion"): [0, 0, 0, 1.0],
                  ("/meshcat/arrows/vx", "visible", "boolean"): not still}
        for (path, prop, jstype), value in values.items():
            ours.key(path, prop, jstype, value, f)
            value = bool(value) if jstype == "boolean" else [float(x) for x in value]
            with theirs.at_frame(_Root(path), f) as frame:
                frame.set_property(prop, jstype, value)
        ours.end_frame(f)
    mine = umsgpack.unpackb(ours.set_animation_bytes(repetitions=2))
    ref = SetAnimation(theirs, play=True, repetitions=2).lower()
    assert {k: v for k, v in mine.items() if k != "animations"} == \
           {k: v for k, v in ref.items() if k != "animations"}
    ref_clips = {a["path"]: a["clip"] for a in ref["animations"]}
    assert {a["path"] for a in mine["animations"]} == set(ref_clips)
    for anim in mine["animations"]:
        ref_clip = ref_clips[anim["path"]]
        assert (anim["clip"]["fps"], anim["clip"]["name"]) == (ref_clip["fps"], ref_clip["name"])
        ref_tracks = {t["name"]: t for t in ref_clip["tracks"]}
        for track in anim["clip"]["tracks"]:
            ref_track = ref_tracks[track["name"]]
            assert track["type"] == ref_track["type"]
            got, want = _held(track["keys"], frames), _held(ref_track["keys"], frames)
            np.testing.assert_allclose(np.array(got, float), np.array(want, float), rtol=1e-6)
        # a still track keeps a handful of keys, not one a frame
    assert sum(len(t["keys"]) for a in mine["animations"] for t in a["clip"]["tracks"]) < 3 * frames


class _Root:
    """What `Animation.at_frame` needs of a visualizer: its path."""

    def __init__(self, path):
        from meshcat.path import Path

        self.path = Path(tuple(p for p in path.split("/") if p))


def test_a_recording_stops_at_its_cap_and_says_so(caplog):
    rec = StreamingRecording(fps=50, max_seconds=0.1)
    for f in range(20):
        rec.key("/meshcat/a", "position", "vector3", [f, 0, 0], f)
        rec.end_frame(f)
    keys = umsgpack.unpackb(rec.set_animation_bytes())["animations"][0]["clip"]["tracks"][0]["keys"]
    assert keys[-1]["time"] == 4 and rec.truncated
    assert "recording stopped after 5 frames" in caplog.text


def test_a_recorded_teleop_run_keeps_its_memory_flat_and_stops_quickly():
    from wlm.experiments.teleop_soak import soak

    result = soak(seconds=8.0, warmup=4.0)
    assert result["exit_code"] == 0 and result["replay_mb"] and result["replay_mb"] > 0.1
    assert result["teleop_rss_growth_kb_per_s"] < 50, result  # 470 KB/s before streaming
    assert result["stop_s"] < 5.0, result  # 2.2 s measured on a 2-core machine under three jobs


def test_the_replay_html_carries_the_animation_after_the_scene(tmp_path):
    import base64
    import re

    html = record_replay(tmp_path / "replay.html", steps=30).read_text()
    viewer_at = html.index("var viewer = new MeshCat.Viewer(")
    commands = re.findall(r'base64,([A-Za-z0-9+/=]+)"\)', html[viewer_at:])
    last = umsgpack.unpackb(base64.b64decode(commands[-1]))
    assert last["type"] == "set_animation" and last["options"]["repetitions"] == 1
    clips = {a["path"]: a["clip"] for a in last["animations"]}
    base = {t["name"]: t for t in clips["/meshcat/robot/base"]["tracks"]}
    assert base[".position"]["keys"][-1]["time"] == 29  # every frame of the run is in it
    colours = {t["name"]: t for t in clips["/meshcat/robot/base/in_charge_policy"]["tracks"]}
    assert [k["value"] for k in colours[".visible"]["keys"]][:1] == [True]
    assert colours[".visible"]["keys"][-1]["value"] is False  # the hand-over to the WBC
