"""The teleop server's entry points: Host/Origin allow-lists (a DNS-rebinding page is refused), one
driving connection at a time (others watch), a safe stop when the driver closes or goes silent,
and a clean shutdown on SIGTERM/SIGHUP (meshcat server stopped, recording saved). Every process
a test starts is gone when it ends."""

import http.client
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ws_client = pytest.importorskip("websockets.sync.client", reason="websockets is not installed")
from websockets.exceptions import InvalidStatus  # noqa: E402

from wlm.hybrid.teleop import TeleopConfig, TeleopServer, TeleopSession  # noqa: E402
from support import serving, teleop_url, wait_until  # noqa: E402

REPO = Path(__file__).resolve().parents[1]




@pytest.fixture(scope="module")
def served():
    """A wbc session behind a real server on a free loopback port, stepped on its own thread."""
    session = TeleopSession(TeleopConfig(mode="wbc", input_timeout=0.4, stop_decel=3.0),
                            echo=lambda text: None)
    with serving(TeleopServer(session)) as server:
        yield session, server


def _connect(server, origin=None):
    return ws_client.connect(f"ws://127.0.0.1:{server.port}/ws", origin=origin, proxy=None,
                             open_timeout=10)


def _recv_until(ws, predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = json.loads(ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
        if predicate(msg):
            return msg
    raise AssertionError("no such message")


def _http(server, path, host, origin=None, upgrade=False):
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    headers = {"Host": host}
    if origin:
        headers["Origin"] = origin
    if upgrade:
        headers.update({"Upgrade": "websocket", "Connection": "Upgrade",
                        "Sec-WebSocket-Version": "13", "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
    conn.request("GET", path, headers=headers)
    status = conn.getresponse().status
    conn.close()
    return status


def test_host_and_origin_allow_lists(served):
    session, server = served
    port = server.port
    for name in ("127.0.0.1", "localhost", "LOCALHOST"):
        assert _http(server, "/state.json", f"{name}:{port}") == 200
    refused = server.refused
    # a rebinding page: its own name resolves to 127.0.0.1, the browser sends it as Host
    assert _http(server, "/state.json", f"evil.example:{port}") == 403
    assert _http(server, "/", f"evil.example:{port}") == 403
    assert _http(server, "/state.json", "127.0.0.1:1") == 403  # another port
    assert _http(server, "/state.json", f"127.0.0.1:{port}", origin="http://evil.example") == 403
    assert _http(server, "/ws", f"evil.example:{port}", upgrade=True) == 403
    assert server.refused == refused + 5
    with pytest.raises(InvalidStatus) as err:
        _connect(server, origin=f"http://evil.example:{port}")
    assert err.value.response.status_code == 403
    with _connect(server, origin=f"http://localhost:{port}") as ws:
        assert json.loads(ws.recv(timeout=5))["type"] == "hello"


def test_one_driver_others_watch_and_a_closed_driver_stops_the_robot(served):
    session, server = served
    with _connect(server) as a, _connect(server) as b:
        assert json.loads(a.recv(timeout=5))["role"] == "driver"
        assert json.loads(b.recv(timeout=5))["role"] == "watcher"
        b.send('{"type": "command", "vx": 0.5}')
        reply = _recv_until(b, lambda m: m["type"] == "error")
        assert "watching" in reply["error"]
        a.send('{"type": "command", "vx": 0.4, "wz": 0.2}')
        wait_until(lambda: session.command.vx == pytest.approx(0.4), 3, "the driver's command")
        # the watcher's messages are neither applied nor counted as input
        b.send('{"type": "command", "vx": -0.5}')
        _recv_until(b, lambda m: m["type"] == "error")
        assert session.command.vx >= 0.0  # 0.4, or ramping down from it if the driver lagged

        a.close()  # the driving tab goes away
        _recv_until(b, lambda m: m == {"type": "role", "role": "driver"})
        assert "driving connection closed" in session.stopped_reason
        for _ in range(10):  # the new driver's heartbeats do not restart the old command
            b.send('{"type": "heartbeat"}')
            time.sleep(0.05)
        wait_until(lambda: session.command.vx == 0.0 and session.command.wz == 0.0, 3, "the stop")
        assert session.stopped_reason
        b.send('{"type": "command", "vx": 0.3}')
        wait_until(lambda: session.command.vx == pytest.approx(0.3) and not session.stopped_reason, 3,
              "the new driver's command")
    wait_until(lambda: server.driver is None and not server.clients, 3, "both connections closed")


def test_a_silent_driver_stops_the_robot_though_a_watcher_talks(served):
    session, server = served
    with _connect(server) as a, _connect(server) as b:
        assert json.loads(a.recv(timeout=5))["role"] == "driver"
        a.send('{"type": "command", "vx": 0.6}')
        wait_until(lambda: session.command.vx == pytest.approx(0.6) and not session.stopped_reason,
              3, "the command")
        deadline = time.monotonic() + 1.5  # the driver says nothing; the watcher heartbeats
        while time.monotonic() < deadline:
            b.send('{"type": "heartbeat"}')
            time.sleep(0.05)
        assert "no input" in session.stopped_reason and session.command.vx < 0.6


def _teleop(tmp_path, *extra):
    out = open(tmp_path / "stdout.txt", "w+")
    proc = subprocess.Popen([sys.executable, "-c", "from wlm.experiments.cli import app; app()",
                             "teleop", "--mode", "wbc", "--port", "0", *extra],
                            cwd=REPO, stdout=out, stderr=subprocess.DEVNULL, text=True)
    return proc, out


def _children(pid: int) -> list[int]:
    import psutil

    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _gone(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_teleop_cleanly_and_saves_the_recording(tmp_path, signum):
    record = tmp_path / "replay.html"
    proc, out = _teleop(tmp_path, "--record", str(record))
    kids: list[int] = []
    try:
        teleop_url(proc, out.name)
        kids = _children(proc.pid)
        assert kids, "the meshcat server runs as a child"
        time.sleep(0.5)  # a few recorded frames
        proc.send_signal(signum)
        assert proc.wait(timeout=30) == 0
        summary = json.loads(Path(out.name).read_text().strip().splitlines()[-1])
        assert summary["stopped_by"] == signal.Signals(signum).name
        assert record.is_file() and "MeshCat" in record.read_text()[:200000]
        wait_until(lambda: all(_gone(k) for k in kids), 10, "the meshcat server to exit")
    finally:
        for pid in [proc.pid, *kids]:
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=10)
        out.close()


def test_the_meshcat_server_exits_when_its_parent_is_killed():
    code = ("from wlm.hybrid.meshcat_server import start_meshcat; import time; h = start_meshcat(); "
            "print(h.process.pid, flush=True); time.sleep(120)")
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    child = None
    try:
        child = int(parent.stdout.readline())
        parent.kill()  # no cleanup runs in the parent
        parent.wait(timeout=10)
        wait_until(lambda: _gone(child), 10, "the orphaned meshcat server to exit")
    finally:
        if parent.poll() is None:
            parent.kill()
        if child is not None and not _gone(child):
            os.kill(child, signal.SIGKILL)
        parent.stdout.close()
