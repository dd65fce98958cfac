// drivelab cockpit: draws what the server streams and sends what the person's hands do.
// The simulation runs on the server in real time; this page only shows frames and sends input
// (raw keys, mouse or gamepad positions: the server smooths and limits them at the simulator's rate).
"use strict";

const $ = (id) => document.getElementById(id);

// What tests and benchmarks read: window.cockpit.telemetry, .latencies_ms (key press -> the first
// frame drawn that shows it), .fps, .frames, .errors.
const cockpit = (window.cockpit = {
  telemetry: null, hello: null, role: null, frames: 0, fps: 0, latencies_ms: [], errors: [], connected: false,
});
window.addEventListener("error", (e) => cockpit.errors.push(String(e.message)));
window.addEventListener("unhandledrejection", (e) => cockpit.errors.push(String(e.reason)));

let ws = null;
let seq = 0;
const pressedAt = new Map(); // input seq -> performance.now() of the key press it carries
const held = new Set();
let mouseAxis = null;
let pad = { axis: null, throttle: 0, brake: 0 };
let lastSent = "";
let mapImage = null;
let fpsCount = 0;
let fpsStart = performance.now();

const KEYS = {
  ArrowUp: "up", KeyW: "up", ArrowDown: "down", KeyS: "down",
  ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right",
};

function send(msg) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg));
}

function sendInput(pressed) {
  const keys = (held.has("right") ? 1 : 0) - (held.has("left") ? 1 : 0);
  const msg = {
    type: "input",
    steer_keys: keys,
    steer_axis: mouseAxis !== null ? mouseAxis : pad.axis,
    throttle: Math.max(held.has("up") ? 1 : 0, pad.throttle),
    brake: Math.max(held.has("down") ? 1 : 0, pad.brake),
  };
  const text = JSON.stringify(msg);
  if (text === lastSent && !pressed) return;
  lastSent = text;
  msg.seq = ++seq;
  if (pressed) pressedAt.set(seq, performance.now());
  send(msg);
}

function isTyping(e) {
  const t = e.target;
  return t && ((t.tagName === "INPUT" && (t.type === "text" || t.type === "number")) || t.tagName === "TEXTAREA");
}

document.addEventListener("keydown", (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey) return; // the browser's shortcuts (Ctrl+R reloads, Ctrl+C copies), not the car's
  if (isTyping(e) || cockpit.role !== "driver") return;
  const k = KEYS[e.code];
  if (k) {
    e.preventDefault();
    if (!held.has(k)) { held.add(k); sendInput(true); }
    return;
  }
  if (e.repeat) return;
  const t = cockpit.telemetry;
  if (e.code === "KeyR") toggleRecord();
  else if (e.code === "KeyP") send({ type: "pause", paused: !(t && t.paused) });
  else if (e.code === "KeyC") send({ type: "reset" });
  else if (e.code === "KeyT") takeOver();
});
document.addEventListener("keyup", (e) => {
  const k = KEYS[e.code];
  if (k && held.delete(k)) sendInput(false);
});
function letGo() { // no key, button or trigger stuck down when the page loses them
  held.clear();
  mouseAxis = null;
  pad = { axis: null, throttle: 0, brake: 0 };
  sendInput(false);
}
window.addEventListener("blur", letGo);
window.addEventListener("gamepaddisconnected", letGo);

const cameras = $("cameras");
function mouseSteer(e) {
  const r = cameras.getBoundingClientRect();
  mouseAxis = Math.max(-1, Math.min(1, ((e.clientX - r.left) / r.width - 0.5) * 2));
  sendInput(false);
}
cameras.addEventListener("mousedown", (e) => { if (cockpit.role === "driver") { mouseSteer(e); e.preventDefault(); } });
window.addEventListener("mousemove", (e) => { if (mouseAxis !== null) mouseSteer(e); });
window.addEventListener("mouseup", () => { if (mouseAxis !== null) { mouseAxis = null; sendInput(false); } });

function pollGamepad() {
  const pads = navigator.getGamepads ? Array.from(navigator.getGamepads()).filter(Boolean) : [];
  if (pads.length && cockpit.role === "driver") {
    const g = pads[0];
    const x = g.axes.length ? g.axes[0] : 0;
    const axis = Math.abs(x) > 0.06 ? Math.max(-1, Math.min(1, x)) : null; // at rest: the keys steer
    const value = (i) => (g.buttons[i] ? g.buttons[i].value : 0);
    const next = { axis, throttle: value(7), brake: value(6) };
    const moved = (a, b) => (a === null) !== (b === null) || Math.abs((a || 0) - (b || 0)) > 0.01;
    if (moved(next.axis, pad.axis) || moved(next.throttle, pad.throttle) || moved(next.brake, pad.brake)) {
      pad = next;
      sendInput(false);
    }
  } else if (pad.axis !== null || pad.throttle || pad.brake) {
    letGo(); // the pad went: none of its last positions stays applied
  }
  requestAnimationFrame(pollGamepad);
}

function toggleRecord() {
  const t = cockpit.telemetry;
  send({ type: "record", on: !(t && t.recording) });
}
function takeOver() {
  const t = cockpit.telemetry;
  if (t) send({ type: "event", event: t.mode === "taken_over" ? "hand_back" : "take_over" });
}

function sendView() {
  const three = $("three").checked;
  for (const n of ["left", "right"]) $("view-" + n).classList.toggle("hidden", !three);
  const names = (cockpit.hello ? cockpit.hello.cameras : ["center"]).filter((n) => three || n === "center");
  send({ type: "view", cameras: [...names, "topdown"] });
}

function fillSelect(select, values, chosen) {
  select.replaceChildren(...values.map((v) => { const o = document.createElement("option"); o.value = o.textContent = v; return o; }));
  if (chosen !== undefined) select.value = chosen;
}

function onHello(msg) {
  cockpit.hello = msg;
  if (msg.role) cockpit.role = msg.role;
  const w = msg.world;
  fillSelect($("pilot"), msg.pilots, cockpit.telemetry ? cockpit.telemetry.pilot : undefined);
  fillSelect($("w-scenario"), msg.scenarios, w.scenario);
  $("w-track").value = w.track;
  $("w-seed").value = w.scenario_seed;
  $("w-scenery").checked = w.scenery; $("w-shadows").checked = w.shadows;
  $("w-lighting").checked = w.vary_lighting; $("w-palette").checked = w.vary_palette;
  $("role").textContent = cockpit.role === "driver" ? "you drive" : "watching";
  $("role").className = "badge " + (cockpit.role === "driver" ? "on" : "off");
  for (const el of document.querySelectorAll("aside button, aside select, #world input")) el.disabled = cockpit.role !== "driver";
  $("three").disabled = false;
  if (msg.map_png) {
    const img = new Image();
    img.onload = () => { mapImage = img; };
    img.src = "data:image/png;base64," + msg.map_png;
  }
  sendView();
}

function drawMap(t) {
  const c = $("map").getContext("2d");
  if (!mapImage || !cockpit.hello) return;
  c.drawImage(mapImage, 0, 0);
  const a = cockpit.hello.map_affine;
  const px = a[0][0] * t.x_m + a[0][1] * t.y_m + a[0][2];
  const py = a[1][0] * t.x_m + a[1][1] * t.y_m + a[1][2];
  c.fillStyle = "#fad21e";
  c.beginPath(); c.arc(px, py, 5, 0, 2 * Math.PI); c.fill();
}

// the page is redrawn 30 times a second: touch the DOM only where something changed
const shown = new Map();
function setText(id, text) {
  if (shown.get(id) === text) return;
  shown.set(id, text);
  $(id).textContent = text;
}
function setClass(id, name) {
  const key = id + "#class";
  if (shown.get(key) === name) return;
  shown.set(key, name);
  $(id).className = name;
}

function bar(id, value, centered) {
  const v = centered ? Math.max(-1, Math.min(1, value)) : Math.max(0, Math.min(1, value));
  const key = id + "#bar";
  if (shown.get(key) === v) return;
  shown.set(key, v);
  const el = $(id);
  el.style.left = centered ? (v < 0 ? 50 + v * 50 : 50) + "%" : "0";
  el.style.width = Math.abs(v) * (centered ? 50 : 100) + "%";
}

const sign = (x, digits) => (x >= 0 ? "+" : "") + x.toFixed(digits);
const MODES = { training: "training mode", autonomous: "autonomous: ", taken_over: "taken over from " };

function showTelemetry(t) {
  if (cockpit.telemetry && cockpit.telemetry.mode !== t.mode) {
    lastSent = ""; // a change of mode lets go of the person's hands on the server: say again what they hold
    sendInput(false);
  }
  cockpit.telemetry = t;
  const driver = cockpit.role === "driver";
  setText("t-speed", t.speed_mph.toFixed(1));
  setText("t-steering", sign(t.steering, 3));
  setText("t-throttle", t.throttle.toFixed(2));
  setText("t-brake", t.brake.toFixed(2));
  bar("b-steering", t.steering, true); bar("b-throttle", t.throttle); bar("b-brake", t.brake);
  setText("t-lap", String(t.lap));
  setText("t-laptime", t.lap_time_s.toFixed(1));
  setText("t-lastlap", t.last_lap_s !== null ? "last " + t.last_lap_s.toFixed(1) + " s" : "");
  setText("t-offset", sign(t.lateral_offset_m, 2));
  setText("t-heading", sign(t.heading_error_deg, 1));
  setText("t-warning", t.warning);
  setClass("t-warning", "badge " + ({ clear: "on", warning: "warn", stop: "stop" }[t.warning] || ""));
  setText("t-obstacle", t.obstacle_m !== null ? `obstacle ${t.obstacle_m.toFixed(1)} m` : "");
  setText("t-autonomy", t.autonomy_pct !== null ? t.autonomy_pct.toFixed(1) + " %" : "–");
  setText("t-interventions", `${t.interventions} safety-driver, ${t.takeovers} take-over${t.takeovers === 1 ? "" : "s"} in ${t.autonomous_s.toFixed(0)} s`);
  setText("t-time", t.t.toFixed(1));
  setText("t-track", String(t.track));
  setText("t-scenario", t.scenario);
  setText("mode", MODES[t.mode] + (t.mode === "training" ? "" : t.pilot));
  setClass("mode", "badge " + (t.mode === "autonomous" ? "on" : t.mode === "taken_over" ? "warn" : ""));
  setClass("btn-training", t.mode === "training" ? "active" : "");
  setClass("btn-autonomous", t.mode !== "training" ? "active" : "");
  setText("btn-takeover", t.mode === "taken_over" ? "Hand back" : "Take over");
  $("btn-takeover").disabled = !driver || t.mode === "training";
  setText("btn-record", t.recording ? "■ Stop recording" : "● Record");
  setClass("btn-record", t.recording ? "recording" : "");
  setText("rec", t.recording ? `recording ${t.recorded_frames} frames` : "not recording");
  setClass("rec", "badge " + (t.recording ? "rec" : "off"));
  setText("record-info", "log: " + t.record_dir + "/driving_log.csv");
  setClass("paused", "badge warn" + (t.paused ? "" : " hidden"));
  setText("btn-pause", t.paused ? "Resume" : "Pause");
  if (document.activeElement !== $("pilot") && $("pilot").value !== t.pilot) $("pilot").value = t.pilot;
  drawMap(t);
}

const utf8 = new TextDecoder();
let framesReceived = 0;
let newestDrawn = 0;
async function onFrame(buffer) {
  const number = ++framesReceived;
  let header;
  try {
    const n = new DataView(buffer).getUint32(0, true);
    header = JSON.parse(utf8.decode(new Uint8Array(buffer, 4, n)));
    let at = 4 + n;
    const decoded = [];
    for (const [name, size] of header.images) {
      const canvas = $("view-" + name);
      if (canvas) decoded.push([canvas, createImageBitmap(new Blob([new Uint8Array(buffer, at, size)], { type: "image/jpeg" }))]);
      at += size;
    }
    const bitmaps = await Promise.all(decoded.map(([, bmp]) => bmp));
    if (number > newestDrawn) { // two frames decode at once: an older one never covers a newer one
      newestDrawn = number;
      decoded.forEach(([canvas], i) => canvas.getContext("2d").drawImage(bitmaps[i], 0, 0, canvas.width, canvas.height));
      showTelemetry(header.telemetry);
    }
    bitmaps.forEach((b) => b.close());
  } finally {
    send({ type: "drawn" }); // the server sends the next frame only to a page that keeps up; a broken one too
  }
  const now = performance.now();
  for (const [s, t0] of pressedAt) {
    if (s <= header.telemetry.ack) { cockpit.latencies_ms.push(now - t0); pressedAt.delete(s); }
  }
  cockpit.frames++;
  fpsCount++;
  if (now - fpsStart >= 1000) {
    cockpit.fps = (fpsCount * 1000) / (now - fpsStart);
    setText("fps", cockpit.fps.toFixed(0) + " frames/s");
    fpsCount = 0; fpsStart = now;
  }
}

function notice(text) {
  const li = document.createElement("li");
  li.textContent = text;
  $("notices").prepend(li);
  while ($("notices").children.length > 5) $("notices").lastChild.remove();
}

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => {
    cockpit.connected = true;
    lastSent = ""; // a new connection knows nothing of the hands yet
    $("connection").textContent = "connected";
    $("connection").className = "badge on";
  };
  ws.onclose = () => {
    cockpit.connected = false;
    $("connection").textContent = "disconnected: retrying";
    $("connection").className = "badge stop";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (e) => {
    if (typeof e.data !== "string") { onFrame(e.data); return; }
    const msg = JSON.parse(e.data);
    if (msg.type === "hello") onHello(msg);
    else if (msg.type === "notice") notice(msg.message);
  };
}

for (const b of document.querySelectorAll("button[data-event]")) b.addEventListener("click", () => send({ type: "event", event: b.dataset.event }));
$("btn-takeover").addEventListener("click", takeOver);
$("btn-record").addEventListener("click", toggleRecord);
$("btn-pause").addEventListener("click", () => send({ type: "pause", paused: !(cockpit.telemetry && cockpit.telemetry.paused) }));
$("btn-reset").addEventListener("click", () => send({ type: "reset" }));
$("pilot").addEventListener("change", () => send({ type: "pilot", name: $("pilot").value }));
$("three").addEventListener("change", sendView);
$("btn-load").addEventListener("click", () => send({
  type: "world",
  track: Math.max(0, parseInt($("w-track").value, 10) || 0),
  scenario: $("w-scenario").value,
  scenario_seed: Math.max(0, parseInt($("w-seed").value, 10) || 0),
  scenery: $("w-scenery").checked, shadows: $("w-shadows").checked,
  vary_lighting: $("w-lighting").checked, vary_palette: $("w-palette").checked,
}));
// buttons, boxes and lists keep no focus: the arrow keys drive the car, not the last control clicked
for (const b of document.querySelectorAll("button")) b.addEventListener("mouseup", () => b.blur());
for (const c of document.querySelectorAll("input[type=checkbox], select")) c.addEventListener("change", () => c.blur());

// what is held is said again every 0.4 s: the server lets go of hands it has not heard of for 1.5 s
setInterval(() => {
  if (held.size || mouseAxis !== null || pad.axis !== null || pad.throttle || pad.brake) { lastSent = ""; sendInput(false); }
}, 400);

connect();
requestAnimationFrame(pollGamepad);
