// wlm teleop page: keyboard, sliders and gamepad -> JSON commands over the websocket;
// the server's readout (commands, mode, controller in charge, monitors) -> the panel.
// Messages are described in hybrid/commands.py. The server checks and clamps everything;
// the page clamps too, so that what it shows is what it sends.
"use strict";

const STEP = { vx: 0.25, wz: 0.1, target: 0.01, grip_yaw: 0.1, grip_pitch: 0.1, grip_roll: 0.1 };  // per key press
const HEARTBEAT_MS = 250;
const GAMEPAD_MS = 50;

const teleop = {
  ws: null, limits: null, errors: [], states: 0, last_state: null, hello: null, lastCmdAt: -1e9,
  cmd: { vx: 0, wz: 0, target: [0.25, 0, 0.15], grip_yaw: 0, grip_pitch: 0, grip_roll: 0, gripper: 1 },
  send(obj) { if (this.ws && this.ws.readyState === 1) this.ws.send(JSON.stringify(obj)); },
  sendRaw(text) { if (this.ws && this.ws.readyState === 1) this.ws.send(text); },
};
window.teleop = teleop;

const $ = (id) => document.getElementById(id);
const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
const SLIDERS = {
  vx: () => teleop.limits.vx, wz: () => teleop.limits.wz,
  tx: () => teleop.limits.target[0], ty: () => teleop.limits.target[1],
  tz: () => teleop.limits.target[2], grip_yaw: () => teleop.limits.grip_yaw,
  grip_pitch: () => teleop.limits.grip_pitch, grip_roll: () => teleop.limits.grip_roll,
  gripper: () => teleop.limits.gripper,
};

function clampCmd() {
  const L = teleop.limits, c = teleop.cmd;
  if (!L) return;
  c.vx = clamp(c.vx, ...L.vx);
  c.wz = clamp(c.wz, ...L.wz);
  c.grip_yaw = clamp(c.grip_yaw, ...L.grip_yaw);
  c.grip_pitch = clamp(c.grip_pitch, ...L.grip_pitch);
  c.grip_roll = clamp(c.grip_roll, ...L.grip_roll);
  c.gripper = clamp(c.gripper, ...L.gripper);
  c.target = c.target.map((v, i) => clamp(v, ...L.target[i]));
}

function showCmd() {
  const c = teleop.cmd;
  const vals = { vx: c.vx, wz: c.wz, tx: c.target[0], ty: c.target[1], tz: c.target[2],
                 grip_yaw: c.grip_yaw, grip_pitch: c.grip_pitch, grip_roll: c.grip_roll,
                 gripper: c.gripper };
  for (const [id, v] of Object.entries(vals)) {
    $(id).value = v;
    $(id + "_out").textContent = v.toFixed(3);
  }
}

function sendCmd() {
  clampCmd();
  showCmd();
  const c = teleop.cmd;
  teleop.lastCmdAt = performance.now();
  teleop.send({ type: "command", vx: c.vx, wz: c.wz, target: c.target, grip_yaw: c.grip_yaw,
                grip_pitch: c.grip_pitch, grip_roll: c.grip_roll, gripper: c.gripper });
}

function adopt(command) {  // take the server's command (after a reset or a safe stop)
  teleop.cmd = { vx: command.vx, wz: command.wz, target: command.target.slice(),
                 grip_yaw: command.grip_yaw, grip_pitch: command.grip_pitch,
                 grip_roll: command.grip_roll, gripper: command.gripper };
  showCmd();
}

// ---- keyboard ---------------------------------------------------------------------------
const KEYS = {
  w: (c) => { c.vx += STEP.vx; }, s: (c) => { c.vx -= STEP.vx; },
  a: (c) => { c.wz += STEP.wz; }, d: (c) => { c.wz -= STEP.wz; },
  ArrowUp: (c) => { c.target[0] += STEP.target; }, ArrowDown: (c) => { c.target[0] -= STEP.target; },
  ArrowLeft: (c) => { c.target[1] += STEP.target; }, ArrowRight: (c) => { c.target[1] -= STEP.target; },
  PageUp: (c) => { c.target[2] += STEP.target; }, PageDown: (c) => { c.target[2] -= STEP.target; },
  q: (c) => { c.grip_yaw += STEP.grip_yaw; }, e: (c) => { c.grip_yaw -= STEP.grip_yaw; },
  r: (c) => { c.grip_pitch += STEP.grip_pitch; }, f: (c) => { c.grip_pitch -= STEP.grip_pitch; },
  z: (c) => { c.grip_roll += STEP.grip_roll; }, c: (c) => { c.grip_roll -= STEP.grip_roll; },
  " ": (c) => { c.gripper = c.gripper > 0.5 ? 0 : 1; },
};
// assists: digit k runs the scripted operator from the k-th phase, Esc stops it
function callAssist(phase) { teleop.send({ type: "assist", phase: phase }); }

function showAssist(a) {
  $("assist_box").hidden = !a;
  if (!a) return;
  const names = a.phases.join(",");
  if ($("assists").dataset.names !== names) {
    $("assists").dataset.names = names;
    $("assists").innerHTML = "";
    a.phases.forEach((name, i) => {
      const b = document.createElement("button");
      b.textContent = `${i + 1} ${name}`;
      b.id = `assist_${name}`;
      b.addEventListener("click", () => callAssist(name));
      $("assists").append(b);
    });
  }
  $("assist_phase").textContent = a.phase || "-";
}

window.addEventListener("keydown", (ev) => {
  const a = teleop.last_state && teleop.last_state.assist;
  if (a && !ev.ctrlKey && !ev.metaKey && !ev.altKey) {
    const k = parseInt(ev.key, 10);
    if (k >= 1 && k <= a.phases.length) { ev.preventDefault(); callAssist(a.phases[k - 1]); return; }
    if (ev.key === "Escape") { ev.preventDefault(); callAssist(null); return; }
  }
}, true);

window.addEventListener("keydown", (ev) => {
  const key = ev.key.length === 1 ? ev.key.toLowerCase() : ev.key;
  const f = KEYS[key];
  if (!f || !teleop.limits || ev.ctrlKey || ev.metaKey || ev.altKey) return;  // browser shortcuts
  ev.preventDefault();
  if (ev.repeat && key === " ") return;
  f(teleop.cmd);
  sendCmd();
});

// ---- sliders, buttons ----------------------------------------------------------------------
function setLimits(limits) {  // the server narrows vx, wz to the controller in charge
  teleop.limits = limits;
  for (const [id, range] of Object.entries(SLIDERS)) {
    const [lo, hi] = range();
    $(id).min = lo; $(id).max = hi;
  }
}

function setupSliders() {
  for (const [id, range] of Object.entries(SLIDERS)) {
    const [lo, hi] = range();
    $(id).min = lo; $(id).max = hi;
    $(id).addEventListener("input", () => {
      const v = parseFloat($(id).value), c = teleop.cmd;
      if (id === "tx") c.target[0] = v; else if (id === "ty") c.target[1] = v;
      else if (id === "tz") c.target[2] = v; else c[id] = v;
      sendCmd();
    });
  }
  for (const r of document.querySelectorAll("input[name=mode]")) {
    r.addEventListener("change", () => teleop.send({ type: "mode", mode: r.value }));
  }
  $("reset").addEventListener("click", () => teleop.send({ type: "reset" }));
  $("stop").addEventListener("click", () => { teleop.cmd.vx = 0; teleop.cmd.wz = 0; sendCmd(); });
}

// ---- gamepad (browser Gamepad API) -----------------------------------------------------------
let lastButtons = [];
function pollGamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  const pad = Array.from(pads || []).find((p) => p && p.connected);
  if (!pad || !teleop.limits) { $("gamepad").textContent = "no gamepad"; return; }
  $("gamepad").textContent = "gamepad: " + pad.id.slice(0, 24);
  const dz = (v) => (Math.abs(v) < 0.12 ? 0 : v);
  const ax = pad.axes.map(dz), c = teleop.cmd, L = teleop.limits;
  c.vx = -(ax[1] || 0) * L.vx[1];           // left stick: drive and turn
  c.wz = -(ax[0] || 0) * L.wz[1];
  c.target[1] -= (ax[2] || 0) * 0.005;      // right stick: target y and x
  c.target[0] -= (ax[3] || 0) * 0.005;
  const b = pad.buttons.map((x) => x.pressed);
  if (b[5]) c.target[2] += 0.005;           // shoulders: target z
  if (b[4]) c.target[2] -= 0.005;
  if (b[0] && !lastButtons[0]) c.gripper = c.gripper > 0.5 ? 0 : 1;  // A: gripper
  lastButtons = b;
  sendCmd();
}

// ---- readout ---------------------------------------------------------------------------------
function showState(st) {
  teleop.last_state = st;
  teleop.states += 1;
  for (const r of document.querySelectorAll("input[name=mode]")) r.checked = r.value === st.mode;
  $("in_charge").textContent = st.in_charge;
  $("in_charge").className = st.in_charge;
  $("safe_stop").textContent = st.safe_stop || "";
  $("notes").textContent = (st.notes || []).join(" ");
  const rows = Object.entries(st.monitors || {}).map(([name, m]) =>
    `<tr class="${m.tripped ? "tripped" : ""}"><td>${name}</td><td>${m.value === null ? "-" : m.value.toFixed(3)}</td>` +
    `<td>${m.tripped ? "TRIPPED" : m.clear ? "clear" : "watch"}</td></tr>`);
  $("monitors").innerHTML = rows.join("");
  const c = st.command;
  if (st.limits) setLimits(st.limits);
  const m = st.measured || { vx: NaN, wz: NaN };
  const L = teleop.limits;
  $("readout").textContent =
    `t ${st.t.toFixed(2)} s  step ${st.step}\n` +
    `vx ${c.vx.toFixed(2)} m/s  wz ${c.wz.toFixed(2)} rad/s  (command)\n` +
    `vx ${m.vx.toFixed(2)} m/s  wz ${m.wz.toFixed(2)} rad/s  (measured)\n` +
    (L ? `limits vx [${L.vx.map((v) => v.toFixed(2)).join(", ")}] m/s  ` +
         `wz [${L.wz.map((v) => v.toFixed(2)).join(", ")}] rad/s (${st.in_charge} in charge)\n` : "") +
    `target [${c.target.map((v) => v.toFixed(3)).join(", ")}] m  yaw ${c.grip_yaw.toFixed(2)}  ` +
    `pitch ${c.grip_pitch.toFixed(2)}  roll ${c.grip_roll.toFixed(2)} rad\n` +
    `gripper ${c.gripper.toFixed(2)}  fallen ${st.fallen}  rejected ${st.rejected}\n` +
    `base [${st.base_pos.map((v) => v.toFixed(2)).join(", ")}] m` +
    (st.switches ? `\nswitches: to WBC ${st.switches.to_fallback}, to policy ${st.switches.to_primary}` : "");
  showTask(st.task);
  showAssist(st.assist);
  // while an assist drives, the page follows its command, so that a key takes over from there
  if (st.assist && st.assist.phase) adopt(st.command);
  // in a safe stop, show what the robot does now; but a readout sent before our latest
  // command is stale: keep the page's values then
  if (st.safe_stop && performance.now() - teleop.lastCmdAt > 1500) adopt(st.command);
}

// what `wlm task` measures, by the task's criteria (sim.tasks.watch)
function taskLines(k) {
  const f = (v, n = 2) => (v === undefined || v === null ? "-" : v.toFixed(n));
  const yes = (b) => (b ? "yes" : "no");
  const lines = [`${k.task}: ${f(k.time_left_s, 1)} s left`];
  if ("hinge_rad" in k) {
    lines.push(`hinge ${f(k.hinge_rad)} rad (open at ${f(k.open_angle_rad)}, widest ${f(k.max_hinge_rad)})`);
    lines.push(`lever ${f(k.lever_rad)} rad (latch clears past ${f(k.latch_clear_angle_rad)}): ` +
               `${k.lever_past_latch ? "past" : "short"}; latch cleared ${yes(k.latch_cleared)}`);
    if ("through_doorway" in k) lines.push(`through the doorway ${yes(k.through_doorway)}`);
  }
  if ("knob_rad" in k) {
    lines.push(`knob ${f(k.knob_rad)} rad, detent ${k.detent} (pitch ${f(k.detent_pitch_rad)}; ` +
               `seated from ${f(k.success_angle_rad)}): ${k.seated ? "seated" : "not yet"}`);
  }
  if ("held" in k) {
    lines.push(`baton ${k.held ? "held" : "not held"} for ${f(k.held_for_s)} s of ` +
               `${f(k.hold_needed_s, 1)} (longest ${f(k.longest_hold_s)} s)`);
  }
  lines.push(`holding ${yes(k.holding)}`);
  return lines.join("\n");
}

function showTask(k) {
  $("task_box").hidden = !k;
  if (!k) return;
  $("task").textContent = taskLines(k);
  const o = $("task_outcome");
  o.textContent = k.outcome ? `${k.outcome} at ${f2(k.outcome_t)} s` : "running";
  o.className = !k.outcome ? "" : k.outcome === "success" ? "success" : "failed";
}

const f2 = (v) => (v === null || v === undefined ? "-" : v.toFixed(2));

function showError(msg) {
  teleop.errors.push(msg);
  const div = document.createElement("div");
  div.textContent = msg.error;
  $("errors").prepend(div);
}

// ---- connection --------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  teleop.ws = ws;
  ws.onopen = () => { $("status").textContent = "connected"; $("status").className = "ok"; };
  ws.onclose = () => {
    $("status").textContent = "disconnected"; $("status").className = "bad";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    if (msg.type === "hello") {
      const first = teleop.limits === null;
      teleop.hello = msg;
      teleop.limits = msg.limits;
      if (first) setupSliders();
      if (msg.meshcat_url && $("view").src !== msg.meshcat_url) $("view").src = msg.meshcat_url;
      adopt(msg.state.command);
      showState(msg.state);
    } else if (msg.type === "state") {
      showState(msg);
    } else if (msg.type === "error") {
      showError(msg);
    }
  };
}

setInterval(() => teleop.send({ type: "heartbeat" }), HEARTBEAT_MS);
setInterval(pollGamepad, GAMEPAD_MS);
connect();
