// The event log pane, newest first, in sentences: the history from GET /api/events on load
// and after every reconnect, then the live events from /ws. Both carry wall time, kind and
// source, which together identify an event across the two (their sequence numbers
// differ). A run is one entry (started, then how it ended) that unfolds to its points.

import { $, api, errorText, fmt, DIGITS } from "./api.js";
import { AXIS_WORD, cap, fmtDuration, fmtTime, identityOf, operatorText, who } from "./words.js";

const MAX_ROWS = 300;
const PROTOCOL = { random_points: "Tables II/III (random points)", sweep: "Figure 5 sweep",
  step: "step response", calibrate: "calibration" };


export function poseWords(d) {
  return `x ${fmt(d.x_um, DIGITS.um)} µm, y ${fmt(d.y_um, DIGITS.um)} µm, γ ${fmt(d.gamma_urad, DIGITS.urad)} µrad`;
}

function signed(v, digits) { const s = fmt(v, digits); return Number(v) > 0 ? `+${s}` : s; }

/** A run's parameters in words. */
export function runWords(params) {
  const p = params || {};
  const k = PROTOCOL[p.kind] || p.kind || "run";
  if (p.kind === "random_points") return `${k}, ${p.n} points, seed ${p.seed}, ${p.loop === "both" ? "both loops" : `${p.loop} loop`}`;
  if (p.kind === "sweep") return `${k} of PZT${p.pzt} over 0…${p.stroke_um} µm in ${p.step_um} µm steps`;
  if (p.kind === "step") {
    // The run's desired pose, as the API stores it (x_um, y_um, gamma_urad).
    const pose = p.desired || {};
    const d = Array.isArray(pose) ? pose : [pose.x_um, pose.y_um, pose.gamma_urad];
    return `${k} to x ${fmt(d[0], 3)} µm, y ${fmt(d[1], 3)} µm, γ ${fmt(d[2], 2)} µrad, ${p.loop === "both" ? "both loops" : `${p.loop} loop`}`;
  }
  if (p.kind === "calibrate") return `${k}: ${p.design} design, ${p.model} model, seed ${p.seed}`;
  return k;
}

// What happened, as a sentence whose subject is who did it.
const SENTENCE = {
  move: (w, d) => `${w} moved to ${poseWords(d)} (move ${d.move_id})`,
  jog: (w, d) => `${w} jogged ${AXIS_WORD[d.axis] || d.axis} by ${signed(d.step, d.axis === "gamma" ? 2 : 3)} ${d.axis === "gamma" ? "µrad" : "µm"} (move ${d.move_id})`,
  loop: (w, d) => `${w} ${d.mode === "closed" ? "closed" : "opened"} the end-effector loop`,
  halt: (w) => `${w} pressed HALT: the stage holds where it stood`,
  reset: (w) => `${w} pressed Reset: the setpoint is where the stage stands`,
  servo: (w, d) => `${w} switched the servo of ${Object.entries(d.servo_on || {}).map(([p, on]) => `PZT${p} ${on ? "on" : "off"}`).join(", ")}`,
  fault: (w, d) => `Fault: ${operatorText(d.message)}; the stage is halted`,
  refused: (w, d) => `${w}: refused — ${operatorText(d.reason)}`,
  rejected: (w, d) => `${w}: not sent — ${d.reason}`,
  run_cancel: (w, d) => `${w} asked run ${d.run_id} to stop`,
  server_start: (w, d) => `The console started on the ${d.stage === "sim" ? "simulated stage" : `${d.stage} stage`}, loop at ${d.loop_hz} Hz${d.halted ? ", halted" : ""}`,
  server_stop: () => "The console stopped",
  control: (w, d) => {
    if (!d.holder) return `${w} gave up control`;
    if (d.forced) return `${who(d.holder)} took control from ${who(d.previous)}`;
    return `${who(d.holder)} took control`;
  },
  calibration: (w, d) => (d.version === "eq5"
    ? `${w} went back to the paper's Jacobian (eq. 5)`
    : `${w} put calibration version ${d.version} (${d.model_kind} model) in force`),
  controller: (w, d) => `${w} changed controller parameters: ${Object.entries(d.changes || {}).map(([k, v]) => `${k} ${v}`).join(", ")}`,
  viser_open: (w) => `${w} opened the 3D view`,
  viser_close: (w) => `${w} closed the 3D view`,
  reconnected: () => "The stage answers again; it stays halted until Reset",
  stage_lost: (w, d) => `The stage process stopped answering: ${operatorText(d.reason)}`,
  storage_fault: (w, d) => `Storage failing, nothing is being recorded: ${operatorText(d.message)}`,
};

const SEVERITY = { halt: "bad", fault: "bad", refused: "warn", rejected: "warn", server_stop: "warn",
  stage_lost: "bad", storage_fault: "bad", reconnected: "info", calibration: "info" };

/** An event as the log's sentence (never raw JSON). */
export function sentence(ev, me = null) {
  const d = ev.data || {};
  // The view's own connection is the person's, not a click's.
  const src = ev.kind.startsWith("viser_") ? identityOf(ev.source) : ev.source;
  const w = who(src, me);
  const make = SENTENCE[ev.kind];
  if (make) return cap(make(cap(w), d));
  const parts = Object.entries(d).map(([k, v]) => `${k} ${typeof v === "object" ? "…" : v}`);
  return `${cap(w)}: ${ev.kind.replace(/_/g, " ")}${parts.length ? ` (${parts.join(", ")})` : ""}`;
}

export class EventLog {
  constructor(control = null) {
    this.control = control;
    this.seen = new Set();
    this.runs = new Map(); // run id -> its entry
  }

  key(ev) { return `${ev.wall_s}|${ev.kind}|${ev.source}`; }

  add(ev) {
    if (ev.kind.startsWith("run_") && ev.kind !== "run_cancel") { this.onRun(ev); return; }
    const byRun = /^run:(\d+)/.exec(ev.source || "");
    if (byRun) { this.onRunStep(Number(byRun[1]), ev); return; } // the run's own moves and loop switches
    const k = this.key(ev);
    if (this.seen.has(k)) return;
    this.seen.add(k);
    const li = this.row(ev.kind, ev.wall_s, SEVERITY[ev.kind] || "");
    li.querySelector(".what").textContent = sentence(ev, this.control && this.control.me);
    this.insert(li);
  }

  row(kind, wall_s, severity) {
    const li = document.createElement("li");
    li.className = severity;
    li.dataset.kind = kind;
    li.dataset.wall = String(wall_s);
    const time = document.createElement("time");
    time.textContent = fmtTime(wall_s);
    const what = document.createElement("span");
    what.className = "what";
    li.append(time, what);
    return li;
  }

  insert(li) {
    const list = $("log");
    const wall = Number(li.dataset.wall);
    let before = list.firstChild; // newest first, by wall time: history may arrive late
    while (before && Number(before.dataset.wall) > wall) before = before.nextSibling;
    list.insertBefore(li, before);
    while (list.childElementCount > MAX_ROWS) {
      const last = list.lastChild;
      if (last.dataset.run) this.runs.delete(Number(last.dataset.run));
      last.remove();
    }
  }

  entry(id, wall_s) {
    let run = this.runs.get(id);
    if (!run) {
      run = { id, params: null, source: "", start: null, end: null, points: [], steps: new Set(), li: null, first: wall_s };
      this.runs.set(id, run);
    }
    return run;
  }

  // A move or loop switch the run made: counted in its entry, not a row of its own.
  onRunStep(id, ev) {
    const run = this.entry(id, ev.wall_s);
    run.steps.add(this.key(ev));
    this.drawRun(run, ev.wall_s);
  }

  // One entry per run: started (with what), its points as they come, how it ended.
  onRun(ev) {
    const d = ev.data || {};
    const run = this.entry(d.run_id, ev.wall_s);
    if (ev.kind === "run_started") { run.params = d.params; run.source = ev.source; run.start = ev.wall_s; }
    if (ev.kind === "run_finished") run.end = { status: d.status, message: d.message, wall_s: ev.wall_s };
    if (ev.kind === "run_progress") run.points.push(d);
    this.drawRun(run, ev.wall_s);
  }

  drawRun(run, wall_s) {
    if (!run.li) {
      run.li = this.row("run", run.start ?? wall_s, "info");
      run.li.dataset.run = String(run.id);
      const details = document.createElement("details");
      details.append(document.createElement("summary"), document.createElement("ol"));
      details.addEventListener("toggle", () => { if (details.open) this.loadPoints(run); });
      run.li.querySelector(".what").append(details);
      this.insert(run.li);
    } else if (run.start !== null && Number(run.li.dataset.wall) !== run.start) {
      run.li.dataset.wall = String(run.start);
      run.li.querySelector("time").textContent = fmtTime(run.start);
      run.li.remove();
      this.insert(run.li);
    }
    const by = who(run.source, this.control && this.control.me);
    const what = run.params ? runWords(run.params) : "a run";
    let text = run.source ? `${cap(by)} started run ${run.id}: ${what}` : `Run ${run.id}`;
    if (run.steps.size) text += ` (${run.steps.size} moves and loop switches of its own)`;
    if (run.end) {
      const took = run.start !== null ? ` after ${fmtDuration(run.end.wall_s - run.start)}` : "";
      text += `; ${run.end.status}${took}${run.end.message ? ` (${operatorText(run.end.message)})` : ""}`;
      run.li.className = run.end.status === "completed" ? "info" : "warn";
    } else text += "; running";
    const summary = run.li.querySelector("summary");
    summary.textContent = `${text}. ${run.points.length ? `${run.points.length} point(s)` : "Points"} ▸`;
    const details = run.li.querySelector("details");
    if (details.open) this.drawPoints(run);
  }

  async loadPoints(run) {
    try {
      const r = await api("GET", `/api/runs/${run.id}`);
      run.points = r.points.map((p) => ({ loop: p.loop, idx: p.idx, point: p }));
    } catch (_) { /* the live points, if any, stay */ }
    this.drawPoints(run);
  }

  drawPoints(run) {
    const ol = run.li.querySelector("details ol");
    ol.replaceChildren(...run.points.map((p) => {
      const li = document.createElement("li");
      li.textContent = pointWords(p);
      return li;
    }));
  }

  // A refusal (409) or rejection this page got from the REST API; a script's stay with it.
  local(err) {
    const kind = err.status === 409 ? "refused" : "rejected";
    const reason = err.status === 409 ? err.message : errorText(err);
    this.add({ wall_s: Date.now() / 1000, kind, source: "this page", data: { reason } });
  }

  async loadHistory() {
    try {
      const rows = await api("GET", "/api/events?limit=200");
      for (const ev of rows.reverse()) this.add(ev); // oldest first: a run starts before it ends
    } catch (_) { /* the live stream still fills the pane */ }
  }
}

/** One point of a run in words: its series and index, and what it measured. */
export function pointWords(p) {
  const pt = p.point || p;
  const head = `${p.loop} #${p.idx + 1}`;
  if (pt.desired && pt.abs_error) {
    return `${head}: to ${poseWords(pt.desired)}; |error| measured x ${fmt(pt.abs_error.x_um, 3)} µm, `
      + `y ${fmt(pt.abs_error.y_um, 3)} µm, γ ${fmt(pt.abs_error.gamma_urad, 2)} µrad`
      + (pt.settled === false ? " (not settled in time)" : "");
  }
  if (pt.settling_s) {
    const s = pt.settling_s;
    return `${head}: settled in x ${fmt(1e3 * s.x_um, 1)} ms, y ${fmt(1e3 * s.y_um, 1)} ms, γ ${fmt(1e3 * s.gamma_urad, 1)} ms`;
  }
  const pose = pt.pose || pt.measured;
  if (pt.target_um && pose) return `${head}: PZT targets ${pt.target_um.map((v) => fmt(v, 2)).join(", ")} µm → ${poseWords(pose)}`;
  return head;
}
