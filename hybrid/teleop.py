"""`wlm teleop`: drive one simulated robot from a browser page, in real time at 50 Hz.

Pieces:
- `TeleopSession`: the simulation side, independent of any server: one MuJoCo world, the
  controller of the chosen mode (policy, wbc, hybrid), the current command, the watchdog, the
  script player, the viewer. `handle(text)` takes one page message (hybrid.commands) and returns
  the reply (an error for a rejected message, None otherwise); `step()` advances one control
  period; `snapshot()` is the readout (commands, mode, who is in charge, monitor states).
- `TeleopServer`: tornado on 127.0.0.1 (by default): `/` the control page
  (hybrid/static/teleop.html, which embeds the meshcat viewer in an iframe), `/ws` its
  websocket, `/state.json` the readout; a real-time loop on the same IOLoop steps the session at
  the control rate, so messages and steps never race.
- `run_teleop`: starts the loopback meshcat server, the session and the server, prints one URL.

Safety: every message is parsed strictly (malformed, unknown or far out-of-range ones are
rejected, replied to and logged; the loop never sees an exception from a message); commands are
clamped to the trained ranges; if no valid message (the page sends a heartbeat every 0.25 s)
arrives for `input_timeout` seconds the robot brings itself to a safe stop: vx and wz ramp to zero,
the gripper target and orientation go back to nominal. A running script counts as the input.

One connection drives at a time: the first page to connect; later ones watch (they get the
readouts, their messages are refused and count as no input). When the driver's connection
closes the robot comes to the same safe stop at once, and the stop holds until the next driver
sends a command (its heartbeats alone do not restart what the closed page last commanded); the
oldest watcher takes over driving. Every request must name the served port on a loopback name
(or the configured host) in its `Host` header, and a browser's `Origin` must be such an http URL:
a page that rebinds its own DNS name to 127.0.0.1 sends its own name in both and gets 403.
SIGTERM and SIGHUP stop the loop like Ctrl-C: the meshcat server is stopped and the `--record`
replay written.
"""

from __future__ import annotations

import errno
import json
import socket
import logging
import signal
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from wlm.sim.config import ResetConfig, SimConfig
from wlm.sim.falls import FallCriteria
from wlm.sim.layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC
from wlm.sim.mujoco_world import MujocoWorld

from .allowlist import allowed_hosts, host_ok, origin_ok
from .commands import CommandLimits, MessageError, TeleopCommand, parse_message
from .controllers import (PolicyUnavailable, build_controller, build_hybrid, load_policy, make_wbc,
                          teleop_modes, wbc_command_ranges)
from .monitors import MonitorInput, build_monitors
from .script import ScriptEvent, ScriptPlayer
from wlm.sim.state_probe import ProbeReadings
from wlm.tasks.assist import task_assist
from .supervisor import PRIMARY, BumplessBlender, SupervisorConfig

log = logging.getLogger("wlm.hybrid.teleop")
STATIC_DIR = Path(__file__).parent / "static"


class PortUnavailable(OSError):
    """The page's port cannot be bound; str(err) says why and what to do."""


def port_problem(host: str, port: int, exc: OSError) -> str:
    why = "is in use" if exc.errno == errno.EADDRINUSE else f"cannot be bound ({exc.strerror})"
    return (f"port {port} on {host} {why}: stop what listens there, pick another --port, or "
            "pass --port 0 for any free port")


def check_port(host: str, port: int) -> None:
    """Raise PortUnavailable now, before anything starts, if the page could not listen there."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as tornado binds
        try:
            sock.bind((host.strip("[]"), port))
        except OSError as exc:
            raise PortUnavailable(port_problem(host, port, exc)) from None


@dataclass(frozen=True)
class TeleopConfig:
    mode: str = "hybrid"
    host: str = "127.0.0.1"
    port: int = 8765  # 0: any free port
    seconds: float | None = None  # [s] sim time limit (None: until interrupted)
    input_timeout: float = 1.0  # [s] no valid message this long: safe stop
    stop_decel: float = 1.5  # [m/s^2] and [rad/s^2]: how fast the safe stop ramps vx, wz down
    readout_every: int = 5  # control steps between readouts to the page (10 Hz)
    seed: int = 0
    checkpoint: Path | None = None
    limits: CommandLimits = field(default_factory=CommandLimits)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)

    def __post_init__(self):
        if self.mode not in teleop_modes():
            raise ValueError(f"unknown mode {self.mode!r}; one of {', '.join(teleop_modes())}")


class TeleopSession:
    """One world, the controller of the current mode, the command and its watchdog."""

    def __init__(self, cfg: TeleopConfig | None = None, script: list[ScriptEvent] | None = None,
                 viewer_factory: Callable[[MujocoWorld], object] | None = None,
                 clock: Callable[[], float] = time.monotonic, echo: Callable[[str], None] = print,
                 model=None, watch=None, recorder=None):
        """model: a MuJoCo model of the robot in a scene (sim.scenes, the robot composed first);
        None: the robot alone on flat ground. watch: the scene's task watch
        (tasks.watch.TaskWatch): its measures and outcome join the readout as "task".
        recorder: a learning.recording.SessionRecorder that records every episode (a reset
        ends one and starts the next; `finish_recording` ends the last). In a scene whose
        task offers them (tasks.assist), the page's assist messages run the scripted
        operator from a phase until stopped or overridden by a command."""
        self.watch, self.recorder = watch, recorder
        self.assist = None
        self.hand_rotvec: np.ndarray | None = None  # the hand an assist left, until turned
        self.task_state: dict | None = None
        self.episode_start = 0.0  # [s] session time of the last reset
        self.cfg = cfg or TeleopConfig()
        self.clock, self.echo = clock, echo
        self.world = MujocoWorld(SimConfig(n_envs=1, n_threads=1, seed=self.cfg.seed,
                                           reset=ResetConfig(yaw_range=0.0)), model=model)
        self.dt = self.world.control_dt
        nominal = self.world.nominal_commands()
        self.nominal_rotvec = nominal[CMD_GRIPPER_ROTVEC].copy()
        lo, hi = self.cfg.limits.target_range()
        self.nominal = TeleopCommand(target=tuple(float(x) for x in np.clip(nominal[CMD_GRIPPER_POS], lo, hi)))
        self.command = self.nominal
        self.script = ScriptPlayer(script) if script else None
        self.viewer = viewer_factory(self.world) if viewer_factory is not None else None
        if watch is not None:
            self.assist = task_assist(watch.scene, self.world)
        self.falls = FallCriteria()
        self.monitors = build_monitors(1)
        self.blender = BumplessBlender(1, self.cfg.supervisor.max_torque_step,
                                       self.cfg.supervisor.max_arm_step)
        self._controllers: dict[str, object] = {}
        self.notes: dict[str, str] = {}
        self.policy_real = False
        self.policy_ranges: dict[str, tuple[float, float]] | None = None  # what it was trained on
        self.wbc_ranges = wbc_command_ranges()
        self.steps, self.t = 0, 0.0
        self.last_input = -np.inf
        self.hold_stop = False  # set when the driver left: stop until a new driver commands
        self.stopped_reason = "waiting for the page"
        self.rejected = 0
        self.errors: deque[str] = deque(maxlen=50)
        self.fallen = False
        self.last_action = np.zeros(12)
        self.applied_commands = self.command.vector(self.nominal_rotvec)
        self.mode = ""
        self.set_mode(self.cfg.mode)
        self.reset()

    # ---- controllers -------------------------------------------------------------------------
    def _policy(self, guarded: bool = True):
        try:
            policy = load_policy(1, self.cfg.checkpoint, guarded)
            self.policy_real = True
            self.policy_ranges = getattr(policy, "command_ranges", None)
            return policy
        except PolicyUnavailable as exc:
            self.policy_real = False
            return exc

    def _build(self, mode: str):
        if mode == "wbc":
            return make_wbc(1)
        if mode not in ("policy", "hybrid"):  # any other registered teleop controller
            return build_controller(mode, 1, self.cfg.checkpoint)
        # in the hybrid the supervisor guards the arm targets, whoever made them
        policy = self._policy(guarded=mode == "policy")
        if mode == "policy":
            if isinstance(policy, PolicyUnavailable):
                self.notes["policy"] = f"{policy}; mode 'policy' runs the WBC instead"
                self.echo(f"note: {self.notes['policy']}")
                return make_wbc(1)
            return policy
        primary = policy
        if isinstance(policy, PolicyUnavailable):
            self.notes["hybrid"] = f"{policy}; mode 'hybrid' supervises a WBC stand-in primary"
            self.echo(f"note: {self.notes['hybrid']}")
            primary = make_wbc(1)
        # the evaluation's hybrid, its monitors reading the world's own signals
        return build_hybrid(1, self.cfg.checkpoint, self.cfg.supervisor, primary=primary,
                            probe=lambda state: ProbeReadings.of(self.world.signals()))

    def controller(self, mode: str | None = None):
        mode = mode or self.mode
        if mode not in self._controllers:
            self._controllers[mode] = self._build(mode)
        return self._controllers[mode]

    def set_mode(self, mode: str) -> None:
        if mode not in teleop_modes():
            raise MessageError(f"unknown mode {mode!r}; one of {', '.join(teleop_modes())}")
        if mode == self.mode:
            return
        ctrl = self.controller(mode)
        if self.mode:  # a switch while running: start warm on the current state, bumpless
            ctrl.reset(np.array([0]), self.world.state())
            self.blender.switch(np.array([0]), self._act(ctrl))
        self.mode = mode
        self.command = self.limits.clamp(self.command)
        log.info("mode %s", mode)

    @property
    def limits(self) -> CommandLimits:
        """The command limits of the current mode: the configured ones cut down to the WBC's
        speed saturation and to the range the policy was trained on, for whichever of the two
        may be in charge (the hybrid: both)."""
        limits = self.cfg.limits
        uses_policy = self.mode in ("policy", "hybrid") and self.policy_real
        if self.mode in ("wbc", "hybrid") or not uses_policy:
            limits = limits.narrowed(**self.wbc_ranges)
        if uses_policy and self.policy_ranges:
            limits = limits.narrowed(**self.policy_ranges)
        return limits

    def in_charge(self) -> str:
        """"policy", "wbc" or "wbc_arm" (the policy balances, the WBC holds the arm after an
        arm-constraint trip): who computes the action now (a WBC stand-in counts as wbc)."""
        if self.mode == "hybrid":
            key = self.in_charge_color_key()
            return "wbc" if (key == "policy" and not self.policy_real) else key
        return "policy" if (self.mode == "policy" and self.policy_real) else "wbc"

    def in_charge_color_key(self) -> str:
        """Viewer colour: the primary (policy slot) is green even when a stand-in fills it."""
        if self.mode == "hybrid":
            ctrl = self.controller()
            if ctrl.active[0] == PRIMARY:
                return "policy"
            return "wbc_arm" if ctrl.arm_only[0] else "wbc"
        return self.in_charge()

    # ---- lifecycle -----------------------------------------------------------------------------
    def reset(self) -> None:
        self.finish_recording()
        if self.assist is not None:
            self.assist.stop()
        self.hand_rotvec = None
        self.world.reset()
        self.episode_start = self.t
        if self.watch is not None:
            self.watch.reset()
            self.task_state = self.watch.update(self.world, 0.0, self.command.gripper)
            self.watch.reset()  # the readout before the first step decides nothing
        if self.recorder is not None:
            self.recorder.start(self.world, session_t=round(self.t, 4))
        state = self.world.state()
        for ctrl in self._controllers.values():
            ctrl.reset(np.array([0]), state)
        for m in self.monitors:
            m.reset(np.array([0]))
        self.blender.reset(np.array([0]))
        self.command = replace(self.nominal, gripper=self.command.gripper)
        self.fallen = False
        log.info("reset")

    def episode_outcome(self) -> str:
        """The episode's outcome by the scene task's criteria ("undecided" until they decide;
        on flat ground "fell" or "undecided")."""
        if self.watch is not None:
            return self.watch.outcome or "undecided"
        return "fell" if self.fallen else "undecided"

    def finish_recording(self):
        """Write the episode being recorded (if any steps); returns its file or None."""
        if self.recorder is None or not self.recorder.recording:
            return None
        return self.recorder.finish(self.episode_outcome(),
                                    episode_time_s=round(self.t - self.episode_start, 4))

    def wbc_source(self) -> np.ndarray:
        """[12] bool: True where the WBC makes the action entry now (a stand-in counts)."""
        if self.mode == "hybrid" and self.policy_real:
            return np.asarray(self.controller().source[0], bool)
        return np.full(12, self.in_charge() != "policy")

    @property
    def finished(self) -> bool:
        return self.cfg.seconds is not None and self.t >= self.cfg.seconds - 1e-9

    # ---- input ---------------------------------------------------------------------------------
    def handle(self, raw) -> dict | None:
        """Apply one page message; the reply for the page (an error dict) or None."""
        try:
            msg = parse_message(raw, self.limits)
            if msg.type == "mode":
                self.set_mode(msg.fields["mode"])
            elif msg.type == "reset":
                self.reset()
            elif msg.type == "command":
                self._override_assist(msg.fields)
                self.command = replace(self.command, **msg.fields)
            elif msg.type == "assist":
                self._call_assist(msg.fields["phase"])
        except MessageError as exc:
            return self._reject(raw, str(exc))
        except Exception as exc:  # never let a message take the loop down
            log.exception("error while applying a message")
            return self._reject(raw, f"internal error: {type(exc).__name__}: {exc}")
        self.last_input = self.clock()
        if msg.type != "heartbeat":
            self.hold_stop = False
        return None

    def _call_assist(self, phase: str | None) -> None:
        if self.assist is None:
            raise MessageError("this scene offers no assists (door, door_push and fan do)")
        if phase is None:
            self._override_assist({})
            return
        try:
            self.assist.start(self.world, phase, self.t - self.episode_start)
        except ValueError as exc:
            raise MessageError(str(exc)) from None
        log.info("assist from %s", phase)

    def _override_assist(self, fields: dict) -> None:
        """The person takes over from the assist's last command (which `command` mirrors,
        clamped to the page's limits), the hand keeping the orientation an assist left until
        they turn it."""
        if any(k in fields and fields[k] != getattr(self.command, k)
               for k in ("grip_yaw", "grip_pitch", "grip_roll")):
            self.hand_rotvec = None
        if self.assisting:
            self.assist.stop()
            log.info("assist stopped")

    @property
    def assisting(self) -> bool:
        return self.assist is not None and self.assist.active

    def release_input(self, reason: str) -> None:
        """The driver is gone: safe stop from the next step on, held until a new command."""
        if self.assisting:
            self._override_assist({})
        self.last_input = -np.inf
        self.hold_stop = True
        self.stopped_reason = f"{reason}: safe stop"
        log.warning(self.stopped_reason)

    def _reject(self, raw, reason: str) -> dict:
        self.rejected += 1
        shown = raw if isinstance(raw, str) else repr(raw)
        shown = shown if len(shown) <= 200 else shown[:200] + "..."
        self.errors.append(reason)
        log.warning("rejected message %r: %s", shown, reason)
        return {"type": "error", "error": reason, "received": shown}

    def _apply_script(self) -> None:
        for ev in self.script.due(self.t):
            if ev.reset:
                self.reset()
            if ev.mode is not None:
                self.set_mode(ev.mode)
            self.command = self.limits.clamp(replace(self.command, **ev.fields))

    def _watchdog(self) -> None:
        if self.script is not None and not self.script.done:
            self.stopped_reason = ""
            return
        if self.script is not None:
            return  # a finished script holds its last command
        if self.clock() - self.last_input <= self.cfg.input_timeout and not self.hold_stop:
            self.stopped_reason = ""
            return
        if not self.stopped_reason:
            self.stopped_reason = f"no input for {self.cfg.input_timeout:g} s: safe stop"
            log.warning(self.stopped_reason)
        if self.assisting:  # a silent page stops its assist too
            self._override_assist({})
        dv = self.cfg.stop_decel * self.dt
        c = self.command
        self.command = replace(c, vx=float(np.sign(c.vx) * max(abs(c.vx) - dv, 0.0)),
                               wz=float(np.sign(c.wz) * max(abs(c.wz) - dv, 0.0)),
                               target=self.nominal.target, grip_yaw=0.0)

    # ---- stepping ------------------------------------------------------------------------------
    def _act(self, ctrl) -> np.ndarray:
        return np.asarray(ctrl.act(self.world.observe(), self.world.state(),
                                   self.applied_commands[None]), dtype=float)

    def step(self) -> None:
        """One control period: input, controller, physics, monitors, viewer."""
        if self.script is not None:
            self._apply_script()
        self._watchdog()
        assisted = self.assisting
        if assisted:  # the operator's command as it issues it (wlm task's, unclamped)
            cmd = self.assist.command(self.world, self.t - self.episode_start)
            self.applied_commands, gripper = cmd.vector.copy(), cmd.gripper
            self.hand_rotvec = cmd.vector[CMD_GRIPPER_ROTVEC].copy()
            v = cmd.vector  # mirrored for the page, which adopts it while assisted
            self.command = self.limits.clamp(replace(
                self.command, vx=float(v[0]), wz=float(v[1]),
                target=tuple(float(x) for x in v[CMD_GRIPPER_POS]), gripper=float(gripper)))
        else:
            self.applied_commands = self.command.vector(self.nominal_rotvec)
            if self.hand_rotvec is not None:
                self.applied_commands[CMD_GRIPPER_ROTVEC] = self.hand_rotvec
            gripper = self.command.gripper
        self.world.set_commands(self.applied_commands[None])
        self.world.set_gripper(np.array([gripper]))
        if self.recorder is not None:
            self.recorder.begin_step(self.world)
        raw = self._act(self.controller())
        action = self.blender(raw)
        if not np.isfinite(action).all():  # only a broken controller gets here
            log.error("non-finite action from mode %s; holding the last action", self.mode)
            action = self.last_action[None]
        self.world.step(action)
        self.last_action = action[0].copy()
        sig = self.world.signals()
        self.fallen = self.fallen or bool(self.falls.fallen(sig)[0])
        if self.mode != "hybrid":
            inp = MonitorInput(self.world.observe(), self.world.state(), ProbeReadings.of(sig),
                               action)
            self._monitor_results = [m.check(inp) for m in self.monitors]
        if self.viewer is not None:
            self.viewer.update(self.world.full_qpos[0], self.applied_commands,
                               self.in_charge_color_key(), sig.arm_contact_force[0])
        self.steps += 1
        self.t += self.dt
        extras = {}
        if self.watch is not None:
            self.task_state = self.watch.update(self.world, self.t - self.episode_start,
                                                gripper)
            extras = {k: v for k, v in self.task_state.items()
                      if k not in ("task", "t", "outcome_t")}
            extras.update(assisted=assisted, assist_phase=self.assist.phase if assisted else None)
        if self.recorder is not None:
            self.recorder.end_step(self.world, action[0], self.wbc_source(), mode=self.mode,
                                   in_charge=self.in_charge(), **extras)

    def monitor_states(self) -> dict:
        if self.mode == "hybrid":
            return self.controller().monitor_states(0)
        return {r.name: {"tripped": bool(r.tripped[0]), "clear": bool(r.clear[0]),
                         "value": float(r.value[0]) if np.isfinite(r.value[0]) else None}
                for r in getattr(self, "_monitor_results", [])}

    def snapshot(self) -> dict:
        """The readout: commands, mode, controller in charge, monitors, robot state."""
        sig = self.world.signals()
        out = {
            "type": "state", "step": self.steps, "t": round(self.t, 4), "mode": self.mode,
            "in_charge": self.in_charge(), "command": self.command.as_dict(),
            "applied_commands": [float(x) for x in self.applied_commands],
            "base_pos": [float(x) for x in sig.base_pos_world[0]],
            "measured": {"vx": float(sig.base_vel_yaw[0, 0]), "wz": float(sig.yaw_rate[0])},
            "limits": self.limits.as_dict(),
            "fallen": self.fallen, "safe_stop": self.stopped_reason, "rejected": self.rejected,
            "monitors": self.monitor_states(), "notes": list(self.notes.values()),
            "script": None if self.script is None else {"done": self.script.done,
                                                         "duration": self.script.duration},
            "task": self.task_state,
            "assist": None if self.assist is None else {"phases": list(self.assist.phases),
                                                        "phase": self.assist.phase},
            "recording": None if self.recorder is None else {
                "folder": str(self.recorder.folder), "episodes": len(self.recorder.written)},
        }
        if self.mode == "hybrid":
            st = self.controller().stats()
            out["switches"] = {"to_fallback": st["switches_to_fallback"],
                               "to_primary": st["switches_to_primary"],
                               "last": st["events"][-1] if st["events"] else None}
        return out

    def hello(self, meshcat_url: str | None) -> dict:
        return {"type": "hello", "meshcat_url": meshcat_url, "modes": list(teleop_modes()),
                "limits": self.limits.as_dict(), "nominal": self.nominal.as_dict(),
                "state": self.snapshot()}


class TeleopServer:
    """tornado app: the page, its websocket and the readout; steps the session in real time."""

    def __init__(self, session: TeleopSession, meshcat_url: str | None = None,
                 host: str = "127.0.0.1"):
        self.session, self.meshcat_url, self.host = session, meshcat_url, host
        self.clients: dict = {}  # connection -> None, in order of arrival (oldest first)
        self.driver = None  # the one connection whose messages are applied
        self.overruns = 0
        self.refused = 0  # requests refused for their Host or Origin header
        self.port: int | None = None
        self._loop = None
        self._stopped = False
        self.stopped_by: str | None = None

    # ---- who may talk to the server ----------------------------------------------------------
    def allowed_hosts(self) -> set[str]:
        """`Host` header values accepted: a loopback name (or the configured host) and the port."""
        return allowed_hosts(self.port, (self.host,))

    def host_ok(self, host: str | None) -> bool:
        return host_ok(host, self.allowed_hosts())

    def origin_ok(self, origin: str | None) -> bool:
        """A browser's `Origin` must be this server on an allowed host; no Origin (a non-browser
        client, which no web page can make) is accepted."""
        return origin_ok(origin, self.allowed_hosts())

    def _check_request(self, handler) -> None:
        import tornado.web

        host, origin = handler.request.headers.get("Host"), handler.request.headers.get("Origin")
        if not self.host_ok(host) or not self.origin_ok(origin):
            self.refused += 1
            log.warning("refused %s with Host %r, Origin %r", handler.request.path, host, origin)
            raise tornado.web.HTTPError(403, reason="Host or Origin not allowed")

    @staticmethod
    def _send(conn, text: str) -> bool:
        """Write to one connection; False if it is closed or closing (a client that reset with
        replies pending is not an error of the server's: nothing to log)."""
        import tornado.iostream
        import tornado.websocket

        try:
            future = conn.write_message(text)
        except (tornado.websocket.WebSocketClosedError, tornado.iostream.StreamClosedError):
            return False
        future.add_done_callback(lambda f: f.exception())  # retrieved: no "never retrieved"
        return True

    def _join(self, conn) -> str:
        self.clients[conn] = None
        if self.driver is None:
            self.driver = conn
        return "driver" if conn is self.driver else "watcher"

    def _leave(self, conn) -> None:
        self.clients.pop(conn, None)
        if conn is not self.driver:
            return
        self.driver = None
        self.session.release_input("the driving connection closed")
        for other in list(self.clients):  # the oldest watcher drives next
            if not self._send(other, json.dumps({"type": "role", "role": "driver"})):
                self.clients.pop(other, None)  # a closing socket
                continue
            self.driver = other
            break

    def make_app(self):
        import tornado.web
        import tornado.websocket

        server = self

        class Handler(tornado.web.RequestHandler):
            def prepare(self):
                server._check_request(self)

            def reply(self, body, content_type: str):
                self.set_header("Cache-Control", "no-store")
                self.set_header("Content-Type", content_type)
                self.write(body)

        class PageHandler(Handler):
            def get(self):
                self.reply((STATIC_DIR / "teleop.html").read_bytes(), "text/html; charset=utf-8")

        class StateHandler(Handler):
            def get(self):
                self.reply(json.dumps(server.session.snapshot()), "application/json")

        class SocketHandler(tornado.websocket.WebSocketHandler):
            def prepare(self):
                server._check_request(self)

            def check_origin(self, origin):
                return server.origin_ok(origin)

            def open(self):
                role = server._join(self)
                server._send(self, json.dumps({**server.session.hello(server.meshcat_url),
                                               "role": role}))

            def on_message(self, message):
                if self is not server.driver:
                    reply = {"type": "error", "error": "watching: another connection drives "
                             "the robot; this one only receives the readout"}
                else:
                    reply = server.session.handle(message)
                if reply is not None:
                    server._send(self, json.dumps(reply))

            def on_close(self):
                server._leave(self)

        return tornado.web.Application([
            (r"/", PageHandler),
            (r"/state.json", StateHandler),
            (r"/ws", SocketHandler),
            (r"/static/(.*)", tornado.web.StaticFileHandler, {"path": str(STATIC_DIR)}),
        ], websocket_max_message_size=64 * 1024)

    def listen(self, host: str, port: int) -> int:
        import tornado.httpserver
        import tornado.netutil

        try:
            sockets = tornado.netutil.bind_sockets(port, address=host)
        except OSError as exc:
            raise PortUnavailable(port_problem(host, port, exc)) from None
        http = tornado.httpserver.HTTPServer(self.make_app())
        http.add_sockets(sockets)
        self.port = sockets[0].getsockname()[1]
        return self.port

    def _broadcast(self, payload: dict) -> None:
        text = json.dumps(payload)
        for client in list(self.clients):
            self._send(client, text)  # a closing socket: its on_close hands the driving on

    def _tick(self) -> None:
        s = self.session
        try:
            s.step()
        except Exception:  # keep the loop alive: log, reset the world, go on
            log.exception("simulation step failed; resetting the world")
            s.reset()
        if s.steps % self.session.cfg.readout_every == 0:
            self._broadcast(s.snapshot())
        if s.finished:
            self.stop()
            return
        self._deadline += s.dt
        now = self._loop.time()
        if now > self._deadline + s.dt:  # more than one period late: count it, do not catch up
            self.overruns += 1
            self._deadline = now
        self._loop.call_at(self._deadline, self._tick)

    def run(self) -> None:
        """Step in real time until the session finishes or stop() is called."""
        import tornado.ioloop

        self._loop = tornado.ioloop.IOLoop.current()
        self._deadline = self._loop.time()
        self._loop.add_callback(self._tick)
        self._loop.start()

    def stop(self) -> None:
        if self._loop is not None and not self._stopped:
            self._stopped = True
            self._loop.add_callback(self._loop.stop)  # thread- and signal-safe

    def stop_on_signals(self, signums=(signal.SIGTERM, signal.SIGHUP)) -> dict:
        """Make these signals stop the loop as Ctrl-C does (main thread only); returns the
        previous handlers for `signal.signal` to restore."""
        def handler(signum, frame):
            self.stopped_by = signal.Signals(signum).name
            log.warning("%s: stopping", self.stopped_by)
            self.stop()

        return {s: signal.signal(s, handler) for s in signums}


def run_teleop(cfg: TeleopConfig, script: list[ScriptEvent] | None = None,
               record: Path | None = None, echo: Callable[[str], None] = print,
               model=None, watch=None, recorder=None) -> dict:
    """Run the meshcat server, the session and the page server until done; returns a summary.
    model, watch, recorder: the scene to drive in, its task watch and the episode recorder
    (see `TeleopSession`)."""
    from .meshcat_server import LOOPBACK, start_meshcat
    from .viewer import RobotViewer

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if cfg.host != LOOPBACK:
        echo(f"warning: the page is served on {cfg.host}, not only on {LOOPBACK}; "
             "the meshcat viewer stays on 127.0.0.1")
    meshcat = start_meshcat()
    viewer = None
    try:
        def make_viewer(world):
            nonlocal viewer
            viewer = RobotViewer(meshcat.vis, world.model)
            if record is not None:
                viewer.start_recording()
            return viewer

        session = TeleopSession(cfg, script, make_viewer, echo=echo, model=model, watch=watch,
                                recorder=recorder)
        server = TeleopServer(session, meshcat.web_url, host=cfg.host)
        port = server.listen(cfg.host, cfg.port)
        previous = server.stop_on_signals()
        echo(f"http://{cfg.host}:{port}/")
        try:
            server.run()
        except KeyboardInterrupt:
            server.stopped_by = "SIGINT"
        finally:
            for signum, old in previous.items():
                signal.signal(signum, old)
        session.finish_recording()  # the episode in flight at a clean stop
        summary = {"steps": session.steps, "t": session.t, "rejected": session.rejected,
                   "overruns": server.overruns, "fallen": session.fallen,
                   "refused": server.refused, "stopped_by": server.stopped_by}
        if recorder is not None:
            summary["record_dataset"] = {"folder": str(recorder.folder),
                                         "episodes": [str(p) for p in recorder.written]}
        if watch is not None:
            summary["outcome"] = session.episode_outcome()
        if record is not None and viewer is not None:
            try:
                path = viewer.save_html(record)
            except RuntimeError as exc:  # a hung viewer server: say so, end cleanly
                summary["record"] = None
                echo(f"error: {exc}")
            else:
                summary["record"] = str(path)
                echo(f"recorded {viewer.frame} frames to {path}")
        return summary
    finally:
        meshcat.close()
