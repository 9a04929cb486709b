"""The meshcat viewer's server cannot stall teleop and answers only loopback pages: a viewer
socket reset with unread data leaves the control loop stepping and SIGTERM still ends the run
with the recording saved; a foreign Host or Origin gets 403 on its web port."""

import http.client
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ws_client = pytest.importorskip("websockets.sync.client", reason="websockets is not installed")
from websockets.exceptions import InvalidStatus  # noqa: E402

from support import teleop_url  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
UPGRADE = ("GET / HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
           "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n")


def _port(url: str) -> int:
    return int(url.split("//", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])


def _get(port: int, path: str, host: str, origin: str | None = None, upgrade=False):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    headers = {"Host": host, **({"Origin": origin} if origin else {})}
    if upgrade:
        headers.update({"Upgrade": "websocket", "Connection": "Upgrade",
                        "Sec-WebSocket-Version": "13",
                        "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
    conn.request("GET", path, headers=headers)
    status = conn.getresponse().status
    conn.close()
    return status


def _steps(port: int) -> int:
    """The teleop loop's step count, from its state.json (a stalled loop times out in 3 s)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=3)
    conn.request("GET", "/state.json", headers={"Host": f"127.0.0.1:{port}"})
    step = json.loads(conn.getresponse().read())["step"]
    conn.close()
    return step


def _reset_viewer_socket(port: int, wait: float) -> None:
    """Open a viewer websocket, read nothing of the scene it is sent, then reset it (RST)."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    sock.sendall(UPGRADE.format(host=f"127.0.0.1:{port}").encode())
    time.sleep(wait)
    sock.sendall(b"\x82\xfe\x10\x00" + b"x" * 64)  # and a frame it never finishes
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


def test_a_reset_viewer_socket_neither_stalls_teleop_nor_blocks_sigterm(tmp_path):
    record = tmp_path / "replay.html"
    out = open(tmp_path / "stdout.txt", "w+")
    proc = subprocess.Popen([sys.executable, "-c", "from wlm.experiments.cli import app; app()",
                             "teleop", "--mode", "wbc", "--port", "0", "--record", str(record)],
                            cwd=REPO, stdout=out, stderr=subprocess.DEVNULL, text=True)
    stop = threading.Event()
    try:
        port = _port(teleop_url(proc, out.name))
        driver = ws_client.connect(f"ws://127.0.0.1:{port}/ws", proxy=None, open_timeout=10)
        driver.__enter__()  # closed below, before the signal
        viewer_port = _port(json.loads(driver.recv(timeout=10))["meshcat_url"])
        # drive so that every step sends the viewer fresh poses
        driver.send('{"type": "command", "vx": 0.4, "wz": 0.5}')

        def heartbeat():
            while not stop.wait(0.1):
                driver.send('{"type": "heartbeat"}')

        threading.Thread(target=heartbeat, daemon=True).start()

        for wait in (0.0, 0.02, 0.1, 0.3):
            _reset_viewer_socket(viewer_port, wait)
        before = _steps(port)
        time.sleep(2.0)
        # a stalled loop makes no step (and state.json times out); 50 steps/s on an idle
        # machine, down to ~25 on two cores shared with other work
        assert _steps(port) - before >= 10, "the control loop stalled"
        stop.set()
        driver.close()
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        # a blocked viewer socket held it until the socket's timeout; a loaded 2-core machine
        # (three jobs) measured 2.05 s for a clean stop
        assert time.monotonic() - started < 5.0, "SIGTERM took longer than 5 s"
        summary = json.loads(Path(out.name).read_text().strip().splitlines()[-1])
        assert summary["stopped_by"] == "SIGTERM"
        assert record.is_file() and "MeshCat" in record.read_text()[:200000]
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        out.close()


def test_a_hung_viewer_server_neither_stalls_teleop_nor_blocks_sigterm(tmp_path):
    import psutil

    out = open(tmp_path / "stdout.txt", "w+")
    proc = subprocess.Popen([sys.executable, "-c", "from wlm.experiments.cli import app; app()",
                             "teleop", "--mode", "wbc", "--port", "0", "--record",
                             str(tmp_path / "replay.html")],
                            cwd=REPO, stdout=out, stderr=subprocess.DEVNULL, text=True)
    server = None
    try:
        port = _port(teleop_url(proc, out.name))
        server = psutil.Process(proc.pid).children()[0]
        server.suspend()  # SIGSTOP: it holds its sockets and answers nothing

        time.sleep(1.0)
        before = _steps(port)
        time.sleep(2.0)
        assert _steps(port) - before >= 10, "the control loop stalled on the viewer server"
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert time.monotonic() - started < 10.0  # the scene request's 3 s, the server's stop
        lines = Path(out.name).read_text().strip().splitlines()
        assert json.loads(lines[-1])["stopped_by"] == "SIGTERM"
        assert any(line.startswith("error: the meshcat server did not send") for line in lines)
    finally:
        if server is not None and server.is_running():
            server.kill()
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        out.close()


def _masked_text_frame(payload: bytes) -> bytes:
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0xFE]) + struct.pack(">H", n))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def test_clients_that_reset_with_replies_pending_leave_no_traceback_in_the_log(tmp_path):
    out, err = open(tmp_path / "out.txt", "w+"), open(tmp_path / "err.txt", "w+")
    proc = subprocess.Popen([sys.executable, "-c", "from wlm.experiments.cli import app; app()",
                             "teleop", "--mode", "wbc", "--port", "0"],
                            cwd=REPO, stdout=out, stderr=err, text=True)
    try:
        port = _port(teleop_url(proc, out.name, err.name))
        for _ in range(4):  # each sends messages that get error replies, reads none, resets
            sock = socket.create_connection(("127.0.0.1", port))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
            sock.sendall(UPGRADE.format(host=f"127.0.0.1:{port}").replace("GET /", "GET /ws")
                         .encode())
            time.sleep(0.1)
            sock.sendall(_masked_text_frame(b'{"type": "bogus", "pad": "' + b"x" * 100 + b'"}')
                         * 200)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            sock.close()
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        log = Path(err.name).read_text()
        assert "rejected message" in log  # the messages did arrive
        assert "Traceback" not in log and "never retrieved" not in log, log[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        out.close()
        err.close()


def test_the_viewer_port_refuses_a_foreign_host_or_origin():
    from wlm.hybrid.meshcat_server import start_meshcat

    import psutil

    handle = start_meshcat()
    try:
        port = _port(handle.web_url)
        # its one TCP port is the web port, on loopback (drawing commands come over ipc://)
        listening = [c.laddr for c in psutil.Process(handle.process.pid).net_connections("inet")
                     if c.status == psutil.CONN_LISTEN]
        assert [(a.ip, a.port) for a in listening] == [("127.0.0.1", port)]
        assert handle.zmq_url.startswith("ipc://")
        for name in ("127.0.0.1", "localhost"):
            assert _get(port, "/static/", f"{name}:{port}") == 200
        assert _get(port, "/static/", f"evil.example:{port}") == 403  # a DNS-rebinding page
        assert _get(port, "/static/", "127.0.0.1:1") == 403
        assert _get(port, "/static/", f"127.0.0.1:{port}", origin="http://evil.example") == 403
        assert _get(port, "/", f"evil.example:{port}", upgrade=True) == 403
        with pytest.raises(InvalidStatus) as err:
            ws_client.connect(f"ws://127.0.0.1:{port}/", origin="http://evil.example",
                              proxy=None, open_timeout=5)
        assert err.value.response.status_code == 403
        # the viewer page's own socket (its Origin is the viewer's port) is served
        with ws_client.connect(f"ws://127.0.0.1:{port}/", origin=f"http://127.0.0.1:{port}",
                               proxy=None, open_timeout=5):
            pass
    finally:
        handle.close()
