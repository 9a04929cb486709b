"""Soak benchmark of `wlm teleop --record`: resident memory growth and the time SIGTERM takes.

Runs teleop (wbc, real time) with a driving script that keeps the robot and its arm moving, for
`--seconds` of wall (= sim) time, sampling the resident memory of the teleop process and of its
meshcat server once a second; then sends SIGTERM and times the exit (the replay is written in
that time). Prints one JSON object: the growth rates in KB/s (least-squares slope after the
warm-up), the stop time in s, and the replay's size.

    .venv/bin/python -m wlm.experiments.teleop_soak --seconds 300

Measured here (2 cores shared with other jobs: 8215 control steps, 164 s of sim time, in the
305 s): teleop's resident memory +2.0 KB/s, the meshcat server's +0.0 KB/s, SIGTERM to exit
1.4 s with a 12.7 MB replay written. With meshcat's own Animation (before streaming) over 30 s:
+474 KB/s and 3.1 s.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def driving_script(path: Path, seconds: float) -> Path:
    """Commands every 0.5 s: forward speed, turning and the gripper target all keep changing."""
    lines = []
    for i in range(int(seconds * 2) + 2):
        t = 0.5 * i
        lines.append(json.dumps({
            "t": t, "vx": round(0.4 * math.sin(0.21 * t), 3), "wz": round(0.5 * math.sin(0.13 * t), 3),
            "target": [round(0.3 + 0.08 * math.sin(0.7 * t), 3),
                       round(0.1 * math.cos(0.5 * t), 3), round(0.2 + 0.05 * math.sin(0.9 * t), 3)]}))
    path.write_text("\n".join(lines) + "\n")
    return path


def _slope(ts: list[float], ys: list[float]) -> float:
    n = len(ts)
    if n < 2:
        return float("nan")
    mt, my = sum(ts) / n, sum(ys) / n
    var = sum((t - mt) ** 2 for t in ts)
    return sum((t - mt) * (y - my) for t, y in zip(ts, ys)) / var if var else float("nan")


def soak(seconds: float, warmup: float = 5.0, record: bool = True) -> dict:
    import psutil

    with tempfile.TemporaryDirectory(prefix="wlm-soak-") as tmp:
        tmp = Path(tmp)
        script = driving_script(tmp / "drive.jsonl", seconds + warmup + 5)
        out = tmp / "replay.html"
        cmd = [sys.executable, "-c", "from wlm.experiments.cli import app; app()", "teleop",
               "--mode", "wbc", "--port", "0", "--script", str(script)]
        if record:
            cmd += ["--record", str(out)]
        log = open(tmp / "stdout.txt", "w+")
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.DEVNULL, text=True)
        try:
            deadline = time.monotonic() + 120
            while "http://" not in (tmp / "stdout.txt").read_text():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("teleop did not start: "
                                       + (tmp / "stdout.txt").read_text()[-500:])
                time.sleep(0.1)
            me = psutil.Process(proc.pid)
            start = time.monotonic()
            samples: dict[str, list[tuple[float, float]]] = {"teleop": [], "meshcat": []}
            while (now := time.monotonic() - start) < warmup + seconds:
                if now >= warmup:
                    samples["teleop"].append((now, me.memory_info().rss / 1024))
                    kids = me.children()
                    if kids:
                        samples["meshcat"].append((now, kids[0].memory_info().rss / 1024))
                time.sleep(1.0)
            stop = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(timeout=60)
            stop_s = time.monotonic() - stop
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log.close()
        summary = json.loads((tmp / "stdout.txt").read_text().strip().splitlines()[-1])
        return {
            "seconds": seconds, "record": record, "exit_code": code, "stop_s": round(stop_s, 3),
            "steps": summary.get("steps"), "overruns": summary.get("overruns"),
            **{f"{k}_rss_growth_kb_per_s": round(_slope([t for t, _ in v], [y for _, y in v]), 2)
               for k, v in samples.items()},
            **{f"{k}_rss_mb_end": round(v[-1][1] / 1024, 1) for k, v in samples.items() if v},
            "replay_mb": round(out.stat().st_size / 2**20, 2) if out.exists() else None,
        }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=300.0, help="measured wall (= sim) time")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds before sampling starts")
    ap.add_argument("--no-record", action="store_true", help="the same run without --record")
    args = ap.parse_args(argv)
    print(json.dumps(soak(args.seconds, args.warmup, record=not args.no_record)))


if __name__ == "__main__":
    main()
