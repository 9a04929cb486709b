"""A meshcat server that listens on the loopback interface only.

meshcat 0.3.2's `ZMQWebSocketBridge` binds its ZMQ socket to the host it is given (127.0.0.1 by
default) but starts its web file server with `app.listen(port)`, i.e. on every interface. This
module runs the same bridge with the web server pinned to 127.0.0.1 and answering only loopback
`Host`/`Origin` headers (hybrid.allowlist), its ZMQ socket on a Unix socket in a private folder
(`start_meshcat`), and viewers that reset or stall dropped without stalling the drawing
commands' replies, as a subprocess
(`python -m wlm.hybrid.meshcat_server`, printing `zmq_url=...` and `web_url=...` like meshcat's own),
and `start_meshcat()` launches it and returns a connected `meshcat.Visualizer`.

The server exits by itself when the process that started it is gone (its parent changes), so
that a parent killed without cleaning up (SIGKILL, a crash) leaves no server behind; SIGTERM and
SIGHUP end it at once.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

from .allowlist import allowed_hosts, host_ok, origin_ok

LOOPBACK = "127.0.0.1"
MAX_PENDING_BYTES = 32 * 2**20  # a viewer that reads nothing is dropped past this much backlog
REPLY_TIMEOUT_MS = 500  # the longest a drawing command may wait for the server's reply
OFFLINE_S = 5.0  # after a timeout, drawing commands are dropped unsent this long

log = logging.getLogger("wlm.hybrid.meshcat_server")


def _bridge_class():
    import tornado.iostream
    import tornado.web
    import tornado.websocket
    from meshcat.servers.zmqserver import (VIEWER_HTML, VIEWER_ROOT, StaticFileHandlerNoCache,
                                           WebSocketHandler, ZMQWebSocketBridge, walk)

    closed_errors = (tornado.websocket.WebSocketClosedError, tornado.iostream.StreamClosedError)

    def check_request(handler, bridge) -> None:
        allowed = allowed_hosts(bridge.fileserver_port)
        headers = handler.request.headers
        if not host_ok(headers.get("Host"), allowed) or not origin_ok(headers.get("Origin"), allowed):
            log.warning("refused %s with Host %r, Origin %r", handler.request.path,
                        headers.get("Host"), headers.get("Origin"))
            raise tornado.web.HTTPError(403, reason="Host or Origin not allowed")

    class StaticHandler(StaticFileHandlerNoCache):
        def initialize(self, bridge, **kwargs):
            self.bridge = bridge
            super().initialize(**kwargs)

        def prepare(self):
            check_request(self, self.bridge)

    class SocketHandler(WebSocketHandler):
        def prepare(self):
            check_request(self, self.bridge)

        def check_origin(self, origin):
            return origin_ok(origin, allowed_hosts(self.bridge.fileserver_port))

        def on_message(self, message):
            # meshcat's handler answers image captures on the ZMQ socket, out of turn with the
            # drawing commands' replies, which leaves the client waiting forever; we never capture
            pass

        def on_close(self):
            self.bridge.websocket_pool.discard(self)

    class LoopbackApplication(tornado.web.Application):
        def listen(self, port, address=None, **kwargs):  # address is forced
            return super().listen(port, address=LOOPBACK, **kwargs)

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):
            return LoopbackApplication([
                (r"/static/(.*)", StaticHandler,
                 {"bridge": self, "path": VIEWER_ROOT, "default_filename": VIEWER_HTML}),
                (r"/", SocketHandler, {"bridge": self}),
            ])

        def _write(self, websocket, data) -> None:
            """Send to one viewer; a closed or stalled one is dropped, never raises."""
            try:
                stream = websocket.ws_connection.stream
                if stream._write_buffer_size > MAX_PENDING_BYTES:
                    log.warning("dropping a viewer that reads nothing")
                    websocket.close()
                    raise tornado.websocket.WebSocketClosedError()
                websocket.write_message(data, binary=True).add_done_callback(
                    lambda future: future.exception())  # a reset later: nothing to report
            except (AttributeError, *closed_errors):
                self.websocket_pool.discard(websocket)

        def forward_to_websockets(self, frames):
            for websocket in list(self.websocket_pool):  # on_close may shrink the pool
                self._write(websocket, frames[2])

        def send_scene(self, websocket):
            for node in walk(self.tree):
                for data in (node.object, *node.properties, node.transform, node.animation):
                    if data is not None:
                        self._write(websocket, data)

        def handle_zmq(self, frames):
            # every request gets exactly one reply, else the client's next send blocks forever
            replied = []
            socket = self.zmq_socket
            send = socket.send

            def reply(*args, **kwargs):
                replied.append(True)
                return send(*args, **kwargs)

            socket.send = reply
            try:
                super().handle_zmq(frames)
            except Exception as exc:  # a bad command must not stall the client
                log.warning("meshcat command failed: %s: %s", type(exc).__name__, exc)
                if not replied:
                    send(f"error: {type(exc).__name__}".encode())
            finally:
                del socket.send

    return LoopbackBridge


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="meshcat server on 127.0.0.1")
    parser.add_argument("--zmq-url", default=None,
                        help="ipc://PATH, or tcp://127.0.0.1:PORT (default: a free TCP port)")
    parser.add_argument("--web-port", type=int, default=None, help="web port (default: free port)")
    args = parser.parse_args(argv)
    if (args.zmq_url is not None and not args.zmq_url.startswith("ipc://")
            and f"//{LOOPBACK}:" not in args.zmq_url):
        parser.error(f"--zmq-url must be an ipc:// path or on {LOOPBACK}")
    _exit_with_parent(os.getppid())
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, lambda *_: os._exit(0))  # nothing to save: the bridge is stateless
    bridge = _bridge_class()(zmq_url=args.zmq_url, host=LOOPBACK, port=args.web_port)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


def _exit_with_parent(parent: int, period: float = 0.5) -> None:
    """Exit when the parent process is gone (then this process is re-parented)."""
    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


@dataclass
class MeshcatHandle:
    """A running loopback meshcat server and a visualizer connected to it."""

    process: subprocess.Popen
    zmq_url: str
    web_url: str
    vis: object  # meshcat.Visualizer
    socket_dir: str | None = None  # the private folder of the ipc:// socket

    def close(self) -> None:
        try:
            self._stop()
        finally:
            if self.socket_dir is not None:
                shutil.rmtree(self.socket_dir, ignore_errors=True)

    def _stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            with contextlib.suppress(ProcessLookupError):  # a stopped server takes it only then
                os.kill(self.process.pid, signal.SIGCONT)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def start_meshcat(web_port: int | None = None, timeout: float = 20.0) -> MeshcatHandle:
    """Start the loopback server as a subprocess and connect a meshcat.Visualizer to it."""
    import meshcat

    # the drawing commands go over a Unix socket in a folder only this user can enter: no TCP
    # port that other local users, or a web page speaking HTTP to it, could reach
    socket_dir = tempfile.mkdtemp(prefix="wlm-meshcat-")
    cmd = [sys.executable, "-u", "-m", "wlm.hybrid.meshcat_server",
           "--zmq-url", f"ipc://{socket_dir}/draw"]
    if web_port is not None:
        cmd += ["--web-port", str(web_port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    urls: dict[str, str] = {}
    deadline = time.monotonic() + timeout
    while len(urls) < 2:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                shutil.rmtree(socket_dir, ignore_errors=True)
                raise RuntimeError(f"the meshcat server did not start (exit {proc.poll()})")
            continue
        key, _, value = line.strip().partition("=")
        if key in ("zmq_url", "web_url"):
            urls[key] = value
    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its own URL; we print ours
        vis = meshcat.Visualizer(zmq_url=urls["zmq_url"])
    _bounded_replies(vis.window)
    return MeshcatHandle(proc, urls["zmq_url"], urls["web_url"], vis, socket_dir)


def _bounded_replies(window, timeout_ms: int = REPLY_TIMEOUT_MS,
                     offline_s: float = OFFLINE_S) -> None:
    """Make a drawing command give up on a server that does not answer, instead of blocking
    its caller (the control loop) for ever: the command is dropped, and so is every one for
    `offline_s` after (a frame sends dozens: each waiting would stall the loop again)."""
    import zmq

    sock = window.zmq_socket
    sock.setsockopt(zmq.RCVTIMEO, timeout_ms)
    sock.setsockopt(zmq.SNDTIMEO, timeout_ms)
    sock.setsockopt(zmq.REQ_RELAXED, 1)  # a new request may follow one that got no reply
    sock.setsockopt(zmq.REQ_CORRELATE, 1)  # and a late reply to the old one is discarded
    send = window.send
    state = {"dropped": 0, "offline_until": 0.0}

    def bounded_send(command):
        if time.monotonic() < state["offline_until"]:
            state["dropped"] += 1
            return
        try:
            send(command)
        except zmq.Again:
            state["dropped"] += 1
            state["offline_until"] = time.monotonic() + offline_s
            log.warning("the meshcat server did not answer in %d ms: drawing paused for %g s "
                        "(%d commands dropped so far)", timeout_ms, offline_s, state["dropped"])

    window.send = bounded_send


if __name__ == "__main__":
    main()
