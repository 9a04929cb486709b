"""Helpers shared by several test files: polling for a condition, a checkpointable model holder,
a controller that sends one constant action, a teleop server on its own thread, `wlm teleop` as a subprocess and the URL it prints, a trainer
run to its end, a short recorded replay."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def wait_until(predicate, timeout: float, what: str, poll: float = 0.02):
    """The first truthy value of `predicate()` within `timeout` seconds, else AssertionError."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class ConstantController:
    """Sends `value` in every entry of the action, whatever it reads (a stand-in whose output
    identifies which controller an action came from)."""

    def __init__(self, value: float):
        self.value = value

    def reset(self, env_ids, state):
        pass

    def act(self, obs, state, commands):
        import numpy as np

        from wlm.sim.layout import ACTION_DIM

        return np.full((obs.shape[0], ACTION_DIM), self.value)


class Holder:
    """The smallest learner `learning.checkpoint.save_checkpoint` accepts: a model, no optimiser."""

    def __init__(self, model):
        self.model = model

    def state_dict(self):
        return {"model": self.model.state_dict(), "optimizer": None, "iteration": 0,
                "learning_rate": 0.0}


@contextlib.contextmanager
def serving(server):
    """`server` (a hybrid.teleop.TeleopServer) listening on a free loopback port and run on its
    own thread and event loop; stopped and joined on exit."""
    import asyncio

    ready = threading.Event()

    def serve():
        asyncio.set_event_loop(asyncio.new_event_loop())
        server.listen("127.0.0.1", 0)
        ready.set()
        server.run()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert ready.wait(30)
    try:
        yield server
    finally:
        server.stop()
        thread.join(10)


def teleop_url(proc, out: Path, diagnostics: Path | None = None, timeout: float = 90) -> str:
    """The http:// line `wlm teleop` (`proc`) writes to the file `out`; AssertionError, with the
    text of `diagnostics` (default: `out`), if it exits first."""
    url = wait_until(lambda: next((line for line in Path(out).read_text().splitlines()
                                   if line.startswith("http://")), None)
                     or proc.poll() is not None, timeout, "the teleop URL")
    assert url is not True, Path(diagnostics or out).read_text()
    return url


@contextlib.contextmanager
def teleop_subprocess(*args: str):
    """`wlm teleop --mode wbc --port 0 *args` as a subprocess, its stdout lines collected as they
    come: yields (url, proc, lines) once it prints its URL (AssertionError if it exits first);
    terminated (killed after 10 s) on exit, the tail of its stderr printed."""
    log = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(
        [sys.executable, "-c", "from wlm.experiments.cli import app; app()", "teleop", "--mode", "wbc",
         "--port", "0", *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=log, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(line.strip() for line in proc.stdout),
                     daemon=True).start()
    try:
        url = wait_until(lambda: next((line for line in lines if line.startswith("http://")), None)
                         or (proc.poll() is not None and "exited"), 60, "the teleop URL")
        assert url != "exited", f"teleop exited: {lines}"
        yield url, proc, lines
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.seek(0)
        tail = log.read()[-3000:]
        log.close()
        print(tail)


def run_trainer(config, path, **kw):
    """A `learning.trainer.Trainer` on `config` in `path`, run to its end and closed."""
    from wlm.learning.trainer import Trainer

    tr = Trainer(config, path, progress=False, **kw)
    try:
        tr.run()
    finally:
        tr.close()
    return tr


def record_replay(path: Path, steps: int) -> Path:
    """A one-env world driven forward (vx 0.3, zero actions) for `steps` steps, recorded by a
    RobotViewer (policy for the first half, wbc after) and saved as the HTML replay `path`."""
    import numpy as np

    from wlm.hybrid.meshcat_server import start_meshcat
    from wlm.hybrid.viewer import RobotViewer
    from wlm.sim import SimConfig, make_world

    handle = start_meshcat()
    try:
        with make_world(SimConfig(n_envs=1, n_threads=1)) as world:
            viewer = RobotViewer(handle.vis, world.model)
            viewer.start_recording()
            cmd = world.nominal_commands()
            cmd[0] = 0.3
            for k in range(steps):
                world.step(np.zeros((1, 12)))
                viewer.update(world.state().qpos[0], cmd, "policy" if k < steps // 2 else "wbc",
                              world.signals().arm_contact_force[0])
            return viewer.save_html(path)
    finally:
        handle.close()
