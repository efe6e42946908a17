// The operator console: live state from /ws, commands through the REST API.
// No build step: plain ES2020, one file. Every command goes through the same REST
// validation a script sees; the page never decides reachability itself.
"use strict";

const STEPS_UM = [0.01, 0.1, 1, 5];
const STEPS_URAD = [1, 10, 100];
const HOLD_DELAY_MS = 400; // a press shorter than this is one step
const HOLD_PERIOD_MS = 120; // then one step per period while held
const CHART_SPAN_S = 30;
const KEY_JOGS = {
  ArrowRight: ["x", 1], ArrowLeft: ["x", -1], ArrowUp: ["y", 1], ArrowDown: ["y", -1],
  PageUp: ["gamma", 1], PageDown: ["gamma", -1],
};

const ui = {
  stepUm: 0.1, stepUrad: 10, snap: null, connected: false, dirty: false,
  runId: null, runTimer: null, history: [], hold: null, jogBusy: false, pressQueue: [],
  mode: "open",
};

const $ = (id) => document.getElementById(id);

// --- REST --------------------------------------------------------------------------

class ApiError extends Error {
  constructor(status, text) { super(text); this.status = status; }
}

function describeError(status, data) {
  if (data && Array.isArray(data.detail)) { // FastAPI's 422: a list of field errors
    return data.detail.map((d) => {
      const where = (d.loc || []).filter((p) => p !== "body").join(".");
      return where ? `${where}: ${d.msg}` : d.msg;
    }).join("; ");
  }
  if (data && typeof data.detail === "string") return data.detail;
  return `HTTP ${status}`;
}

async function api(method, path, body) {
  const opt = { method, headers: {}, credentials: "same-origin" };
  if (body !== undefined) {
    opt.headers["Content-Type"] = "application/json";
    opt.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, opt);
  } catch (err) {
    throw new ApiError(0, `the server did not answer (${err.message})`);
  }
  const text = await resp.text();
  let data = text;
  try { data = text ? JSON.parse(text) : null; } catch (_) { /* plain text body */ }
  if (!resp.ok) throw new ApiError(resp.status, describeError(resp.status, data));
  return data;
}

const STATUS_WORDS = { 0: "No connection", 401: "Not authorised", 404: "Not found",
  408: "Timed out", 409: "Refused", 422: "Invalid input", 503: "Stage unavailable" };

function showMessage(text, kind = "error") {
  const box = $("message");
  box.textContent = text;
  box.className = `message ${kind}`;
  box.hidden = false;
  clearTimeout(showMessage.timer);
  showMessage.timer = setTimeout(() => { box.hidden = true; }, kind === "error" ? 10000 : 4000);
}

function showError(err) {
  const word = err instanceof ApiError ? (STATUS_WORDS[err.status] || `Error ${err.status}`) : "Error";
  showMessage(`${word}: ${err.message}`, "error");
}

async function command(method, path, body) {
  try { return await api(method, path, body); } catch (err) { showError(err); return null; }
}

// --- the state stream --------------------------------------------------------------

function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws`);
  ws.onopen = () => { ui.connected = true; setPill("conn", "connected", "good"); };
  ws.onmessage = (msg) => {
    const m = JSON.parse(msg.data);
    if (m.type === "state") { ui.snap = m.data; ui.dirty = true; record(m.data); }
    else if (m.type === "event") onEvent(m.data);
  };
  ws.onclose = () => {
    if (ui.connected) showMessage("Lost the connection to the console; reconnecting…");
    ui.connected = false;
    stopHold();
    setPill("conn", "disconnected", "bad");
    setTimeout(connect, 1000);
  };
}

function onEvent(ev) {
  if (ev.kind === "fault") showMessage(`Fault: ${ev.data.message || JSON.stringify(ev.data)}`);
  if (ev.kind.startsWith("run_") && ev.data.run_id === ui.runId) scheduleRunFetch();
  if (ev.kind === "run_finished") loadRuns();
  // issue 10: storage faults and a forced hand-over of control are shown to every page
  if (ev.kind === "storage_fault") showMessage(`Storage failing, nothing is being recorded: ${ev.data.message}`);
  if (ev.kind === "control" && ev.data.forced) showMessage(`${ev.data.holder} took control from ${ev.data.previous}`, "info");
}

function setPill(id, text, kind) {
  const el = $(id);
  el.textContent = text;
  el.className = `pill ${kind}`;
}

const fmt = (v, digits) => (v === null || v === undefined ? "—" : Number(v).toFixed(digits));

function showPose(prefix, pose) {
  $(`${prefix}-x`).textContent = fmt(pose && pose.x_um, 3);
  $(`${prefix}-y`).textContent = fmt(pose && pose.y_um, 3);
  $(`${prefix}-g`).textContent = fmt(pose && pose.gamma_urad, 2);
}

function render() {
  requestAnimationFrame(render);
  if (!ui.dirty || !ui.snap) return;
  ui.dirty = false;
  const s = ui.snap;
  showPose("sp", s.setpoint);
  showPose("me", s.measured);
  showPose("tr", s.true);
  for (let i = 0; i < 3; i++) {
    $(`at-${i}`).textContent = fmt(s.actuators.target_um[i], 3);
    $(`as-${i}`).textContent = fmt(s.actuators.measured_um[i], 3);
    $(`av-${i}`).textContent = fmt(s.actuators.voltage_v[i], 1);
  }
  setPill("ontarget", s.on_target ? "on target" : (s.moving ? "moving" : "settling"),
    s.on_target ? "good" : "warn");
  const stage = s.fault ? `fault: ${s.fault}` : s.halted ? "halted" : s.owner ? `held by ${s.owner}` : "ready";
  setPill("stagestate", stage, s.fault || s.halted ? "bad" : s.owner ? "warn" : "good");
  ui.mode = s.loop;
  $("loop-mode").textContent = s.loop;
  $("loop-toggle").setAttribute("aria-checked", String(s.loop === "closed"));
  drawChart();
}

// --- jogging -----------------------------------------------------------------------

function stepText() { return `${ui.stepUm} µm · ${ui.stepUrad} µrad`; }

function buildLadder(boxId, steps, unit, key) {
  const box = $(boxId);
  for (const v of steps) {
    const label = document.createElement("label");
    const input = document.createElement("input");
    input.type = "radio";
    input.name = boxId;
    input.value = String(v);
    input.checked = v === ui[key];
    input.setAttribute("aria-label", `step ${v} ${unit}`);
    input.addEventListener("change", () => setStep(key, v));
    label.append(input, ` ${v}`);
    box.append(label);
  }
}

function setStep(key, value) {
  ui[key] = value;
  const box = key === "stepUm" ? "steps-um" : "steps-urad";
  for (const input of $(box).querySelectorAll("input")) input.checked = Number(input.value) === value;
  $("step-now").textContent = stepText();
}

function shiftStep(key, steps, by) {
  const i = Math.min(steps.length - 1, Math.max(0, steps.indexOf(ui[key]) + by));
  setStep(key, steps[i]);
}

// One jog in flight at a time, so holding never floods the API. A repeat that finds
// one in flight is dropped; a fresh press is queued, so no key press is ever lost.
async function jogOnce(axis, dir, press = false) {
  if (ui.jogBusy) {
    if (press && ui.pressQueue.length < 10) ui.pressQueue.push([axis, dir]);
    return;
  }
  ui.jogBusy = true;
  const step = dir * (axis === "gamma" ? ui.stepUrad : ui.stepUm);
  try {
    await api("POST", "/api/jog", { axis, step });
  } catch (err) {
    stopHold();
    ui.pressQueue.length = 0;
    showError(err);
  } finally {
    ui.jogBusy = false;
  }
  const next = ui.pressQueue.shift();
  if (next) jogOnce(next[0], next[1], true);
}

function startHold(axis, dir, key = null) {
  stopHold();
  const hold = { axis, dir, key, timer: null };
  ui.hold = hold;
  jogOnce(axis, dir, true);
  const repeat = () => {
    if (ui.hold !== hold) return;
    jogOnce(axis, dir);
    hold.timer = setTimeout(repeat, HOLD_PERIOD_MS);
  };
  hold.timer = setTimeout(repeat, HOLD_DELAY_MS);
}

function stopHold() {
  if (ui.hold) clearTimeout(ui.hold.timer);
  ui.hold = null;
}

function wireJogPad() {
  const pad = $("jogpad");
  for (const btn of pad.querySelectorAll("button[data-axis]")) {
    const axis = btn.dataset.axis;
    const dir = Number(btn.dataset.dir);
    btn.addEventListener("pointerdown", (e) => {
      if (e.button !== 0) return;
      btn.setPointerCapture(e.pointerId);
      startHold(axis, dir);
    });
    for (const t of ["pointerup", "pointercancel", "lostpointercapture"]) btn.addEventListener(t, stopHold);
    btn.addEventListener("click", (e) => { if (e.detail === 0) jogOnce(axis, dir, true); }); // Enter/Space
  }
  pad.addEventListener("keydown", onPadKey);
  pad.addEventListener("keyup", (e) => { if (ui.hold && ui.hold.key === e.key) stopHold(); });
  pad.addEventListener("focusout", (e) => { if (!pad.contains(e.relatedTarget)) stopHold(); });
  window.addEventListener("blur", stopHold);
  document.addEventListener("visibilitychange", () => { if (document.hidden) stopHold(); });
}

// The 3D view is a same-origin iframe (/viser/ is proxied), so while it has focus the same
// keys jog there too: captured before viser sees them, and a held jog stops when it loses
// focus. Escape halts from inside the view as it does everywhere else on the page.
function wireViewKeys() {
  const frame = $("view3d");
  frame.addEventListener("load", () => {
    const win = frame.contentWindow;
    if (!win || win.location.origin !== location.origin) return;
    win.addEventListener("keydown", (e) => {
      if (e.key === "Escape") { command("POST", "/api/halt"); return; }
      if (e.target && ["INPUT", "TEXTAREA", "SELECT"].includes(e.target.tagName)) return;
      onPadKey(e);
      if (e.defaultPrevented) e.stopPropagation();
    }, true);
    win.addEventListener("keyup", (e) => { if (ui.hold && ui.hold.key === e.key) stopHold(); }, true);
    win.addEventListener("blur", stopHold);
  });
}

function onPadKey(e) {
  const jog = KEY_JOGS[e.key];
  if (jog) {
    e.preventDefault(); // no scrolling, no radio changes
    if (!e.repeat) startHold(jog[0], jog[1], e.key); // our own repeat, not the OS's
    return;
  }
  const ladders = { "[": ["stepUm", STEPS_UM, -1], "]": ["stepUm", STEPS_UM, 1],
    "{": ["stepUrad", STEPS_URAD, -1], "}": ["stepUrad", STEPS_URAD, 1] };
  if (ladders[e.key]) {
    e.preventDefault();
    shiftStep(...ladders[e.key]);
  }
}

// --- commands ----------------------------------------------------------------------

function targetPose() {
  const form = $("target");
  const pose = {};
  for (const name of ["x_um", "y_um", "gamma_urad"]) {
    const raw = form.elements[name].value.trim();
    const v = Number(raw);
    if (raw === "" || !Number.isFinite(v)) throw new ApiError(422, `${name}: enter a finite number`);
    pose[name] = v;
  }
  return pose;
}

function wireCommands() {
  $("halt").addEventListener("click", () => command("POST", "/api/halt"));
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") command("POST", "/api/halt"); });
  $("reset").addEventListener("click", () => command("POST", "/api/reset"));
  $("loop-toggle").addEventListener("click", async () => {
    const mode = ui.mode === "closed" ? "open" : "closed";
    const ok = await command("PUT", "/api/loop", { mode });
    if (ok) showMessage(`End-effector loop ${mode}`, "info");
  });
  $("check").addEventListener("click", async () => {
    const out = $("check-result");
    try {
      const r = await api("POST", "/api/check", targetPose());
      const targets = r.targets_um.map((v) => v.toFixed(3)).join(", ");
      out.textContent = r.reachable ? `reachable: PZT targets ${targets} µm` : r.message;
      out.className = r.reachable ? "good" : "bad";
    } catch (err) { out.textContent = ""; showError(err); }
  });
  $("target").addEventListener("submit", async (e) => {
    e.preventDefault();
    try {
      const r = await api("POST", "/api/move", { ...targetPose(), wait: false });
      $("check-result").textContent = `moving (move ${r.move_id})`;
      $("check-result").className = "good";
    } catch (err) { showError(err); }
  });
}

// --- the error chart ---------------------------------------------------------------

function record(s) {
  if (!s.measured) return;
  const exy = Math.hypot(s.setpoint.x_um - s.measured.x_um, s.setpoint.y_um - s.measured.y_um);
  const eg = Math.abs(s.setpoint.gamma_urad - s.measured.gamma_urad);
  ui.history.push([s.t_s, exy, eg]);
  while (ui.history.length && ui.history[0][0] < s.t_s - CHART_SPAN_S) ui.history.shift();
}

function drawChart() {
  const c = $("chart");
  const g = c.getContext("2d");
  const w = c.width, h = c.height, pad = 28;
  g.clearRect(0, 0, w, h);
  g.strokeStyle = "#bbb";
  g.strokeRect(pad, 4, w - 2 * pad, h - 20);
  const data = ui.history;
  if (data.length < 2) return;
  const t1 = data[data.length - 1][0], t0 = t1 - CHART_SPAN_S;
  const series = [[1, "#1f6fd1", 0], [2, "#e07b00", w - pad + 3]];
  for (const [k, color, labelX] of series) {
    const top = Math.max(...data.map((d) => d[k]), 1e-9);
    g.strokeStyle = color;
    g.beginPath();
    data.forEach((d, i) => {
      const x = pad + ((d[0] - t0) / CHART_SPAN_S) * (w - 2 * pad);
      const y = 4 + (h - 20) * (1 - d[k] / top);
      if (i) g.lineTo(x, y); else g.moveTo(x, y);
    });
    g.stroke();
    g.fillStyle = color;
    g.font = "10px sans-serif";
    g.fillText(top.toPrecision(2), labelX, 12);
  }
  g.fillStyle = "#666";
  g.fillText(`−${CHART_SPAN_S} s`, pad, h - 4);
  g.fillText("now", w - pad - 18, h - 4);
}

// --- runs --------------------------------------------------------------------------

const POSE_KEYS = ["x_um", "y_um", "gamma_urad"];
const cells = (pose, digits) => POSE_KEYS.map((k, i) => fmt(pose && pose[k], i === 2 ? 2 : digits));

function showRun(run) {
  const body = $("run-points").querySelector("tbody");
  body.replaceChildren(...run.points.map((p) => {
    const tr = document.createElement("tr");
    const row = [p.idx + 1, p.loop, ...cells(p.desired, 3), ...cells(p.measured, 3),
      ...cells(p.abs_error, 3), ...cells(p.true_abs_error, 4)];
    for (const v of row) { const td = document.createElement("td"); td.textContent = v; tr.append(td); }
    return tr;
  }));
  for (const tr of $("run-means").querySelectorAll("tbody tr")) {
    const dof = tr.dataset.dof, digits = dof === "gamma_urad" ? 2 : 3;
    const tds = tr.querySelectorAll("td");
    ["open", "closed"].forEach((mode, j) => {
      const pick = (table) => (table && table[mode] ? fmt(table[mode][dof], digits) : "");
      tds[3 * j].textContent = pick(run.mean_abs_error);
      tds[3 * j + 1].textContent = pick(run.mean_true_abs_error);
      tds[3 * j + 2].textContent = pick(run.paper_mean_abs_error);
    });
  }
  const csv = $("run-csv");
  csv.href = `/api/runs/${run.id}/csv`;
  csv.download = `run-${run.id}.csv`;
  csv.hidden = false;
  $("run-status").textContent = `run ${run.id}: ${run.status}, ${run.points_done} point(s)` +
    (run.message ? ` — ${run.message}` : "");
  $("run-cancel").disabled = run.status !== "running";
  if (run.status !== "running") { clearInterval(ui.runTimer); ui.runTimer = null; }
}

async function fetchRun(id) {
  const run = await command("GET", `/api/runs/${id}`);
  if (run && run.id === ui.runId) showRun(run);
}

function scheduleRunFetch() {
  clearTimeout(scheduleRunFetch.timer);
  scheduleRunFetch.timer = setTimeout(() => fetchRun(ui.runId), 50);
}

function followRun(id) {
  ui.runId = id;
  clearInterval(ui.runTimer);
  fetchRun(id);
  ui.runTimer = setInterval(() => fetchRun(id), 1000); // in case a stream event is missed
}

async function loadRuns() {
  const runs = await command("GET", "/api/runs");
  if (!runs) return;
  const body = $("runs").querySelector("tbody");
  body.replaceChildren(...runs.map((r) => {
    const tr = document.createElement("tr");
    const when = new Date(r.created_s * 1000).toLocaleString();
    const total = r.n * (r.loop === "both" ? 2 : 1); // n points per loop mode
    for (const v of [r.id, r.status, `${r.points_done}/${total}`, r.loop, r.seed, when]) {
      const td = document.createElement("td"); td.textContent = v; tr.append(td);
    }
    const td = document.createElement("td");
    const btn = document.createElement("button");
    btn.textContent = "show";
    btn.setAttribute("aria-label", `Show run ${r.id}`);
    btn.addEventListener("click", () => followRun(r.id));
    td.append(btn);
    tr.append(td);
    return tr;
  }));
}

function wireRuns() {
  $("run-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const f = e.target.elements;
    const body = { kind: "random_points", n: Number(f.n.value), seed: Number(f.seed.value), loop: f.loop.value };
    const r = await command("POST", "/api/runs", body);
    if (r) { followRun(r.id); loadRuns(); }
  });
  $("run-cancel").addEventListener("click", () => {
    if (ui.runId !== null) command("POST", `/api/runs/${ui.runId}/cancel`);
  });
}

// The target form starts at the middle of the γ range, where the x-y region is widest.
async function centreTarget() {
  const ws = await command("GET", "/api/workspace");
  if (!ws) return;
  const [lo, hi] = ws.gamma_range_urad;
  $("target").elements.gamma_urad.value = (0.5 * (lo + hi)).toFixed(1);
}

// --- start -------------------------------------------------------------------------

function start() {
  buildLadder("steps-um", STEPS_UM, "µm", "stepUm");
  buildLadder("steps-urad", STEPS_URAD, "µrad", "stepUrad");
  $("step-now").textContent = stepText();
  wireJogPad();
  wireViewKeys();
  wireCommands();
  wireRuns();
  $("view3d").src = `/viser/${location.search}`; // the token, if any, travels along
  connect();
  loadRuns();
  centreTarget();
  requestAnimationFrame(render);
}

document.addEventListener("DOMContentLoaded", start);
