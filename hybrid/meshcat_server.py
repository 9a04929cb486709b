"""A meshcat server that listens on the loopback interface only.

meshcat 0.3.2's `ZMQWebSocketBridge` binds its ZMQ socket to the host it is given (127.0.0.1 by
default) but starts its web file server with `app.listen(port)`, i.e. on every interface. This
module runs the same bridge with the web server pinned to 127.0.0.1, as a subprocess
(`python -m hybrid.meshcat_server`, printing `zmq_url=...` and `web_url=...` like meshcat's own),
and `start_meshcat()` launches it and returns a connected `meshcat.Visualizer`.

The server exits by itself when the process that started it is gone (its parent changes), so
that a parent killed without cleaning up (SIGKILL, a crash) leaves no server behind; SIGTERM and
SIGHUP end it at once.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

LOOPBACK = "127.0.0.1"


def _bridge_class():
    import tornado.web
    from meshcat.servers.zmqserver import (VIEWER_HTML, VIEWER_ROOT, StaticFileHandlerNoCache,
                                           WebSocketHandler, ZMQWebSocketBridge)

    class LoopbackApplication(tornado.web.Application):
        def listen(self, port, address=None, **kwargs):  # noqa: ARG002 - address is forced
            return super().listen(port, address=LOOPBACK, **kwargs)

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):
            return LoopbackApplication([
                (r"/static/(.*)", StaticFileHandlerNoCache,
                 {"path": VIEWER_ROOT, "default_filename": VIEWER_HTML}),
                (r"/", WebSocketHandler, {"bridge": self}),
            ])

    return LoopbackBridge


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="meshcat server on 127.0.0.1")
    parser.add_argument("--zmq-url", default=None, help="tcp://127.0.0.1:PORT (default: free port)")
    parser.add_argument("--web-port", type=int, default=None, help="web port (default: free port)")
    args = parser.parse_args(argv)
    if args.zmq_url is not None and f"//{LOOPBACK}:" not in args.zmq_url:
        parser.error(f"--zmq-url must be on {LOOPBACK}")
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

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def start_meshcat(web_port: int | None = None, timeout: float = 20.0) -> MeshcatHandle:
    """Start the loopback server as a subprocess and connect a meshcat.Visualizer to it."""
    import meshcat

    cmd = [sys.executable, "-u", "-m", "hybrid.meshcat_server"]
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
                raise RuntimeError(f"the meshcat server did not start (exit {proc.poll()})")
            continue
        key, _, value = line.strip().partition("=")
        if key in ("zmq_url", "web_url"):
            urls[key] = value
    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its own URL; we print ours
        vis = meshcat.Visualizer(zmq_url=urls["zmq_url"])
    return MeshcatHandle(proc, urls["zmq_url"], urls["web_url"], vis)


if __name__ == "__main__":
    main()
