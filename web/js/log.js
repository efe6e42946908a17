// The event log pane, newest first: the history from GET /api/events on load and after
// every reconnect, then the live events from /ws. Both carry wall time, kind and source,
// which together identify an event across the two (their sequence numbers differ).

import { $, api, errorText, fmt, DIGITS } from "./api.js";

const MAX_ROWS = 300;
const HIDDEN = new Set(["run_progress"]);

function pose(d) {
  return `x ${fmt(d.x_um, DIGITS.um)} µm, y ${fmt(d.y_um, DIGITS.um)} µm, γ ${fmt(d.gamma_urad, DIGITS.urad)} µrad`;
}

// What happened, in the README's words.
const DESCRIBE = {
  move: (d) => `move ${d.move_id} to ${pose(d)}`,
  jog: (d) => `jog ${d.axis} by ${d.step} ${d.axis === "gamma" ? "µrad" : "µm"} (move ${d.move_id})`,
  loop: (d) => `end-effector loop ${d.mode}`,
  halt: () => "HALT",
  reset: () => "reset: the setpoint is the current position",
  fault: (d) => `fault: ${d.message}`,
  refused: (d) => `refused: ${d.reason}`,
  rejected: (d) => `rejected: ${d.reason}`,
  run_started: (d) => `run ${d.run_id} started (${d.params ? `${d.params.n} points, seed ${d.params.seed}, loop ${d.params.loop}` : ""})`,
  run_cancel: (d) => `run ${d.run_id} cancel asked`,
  run_finished: (d) => `run ${d.run_id} ${d.status}${d.message ? `: ${d.message}` : ""}`,
  server_start: (d) => `server started (${d.stage === "sim" ? "simulated stage" : d.stage}, loop ${d.loop_hz} Hz)`,
  server_stop: () => "server stopped",
};

const SEVERITY = { halt: "bad", fault: "bad", refused: "warn", rejected: "warn", run_finished: "info", server_stop: "warn" };

// Sources name who did it (server/identity.py): an operator's name, or "script:ADDR",
// with "#label" after it (the client's X-Client, or "viser" for a 3D view click).
function who(source) {
  const [id, label] = (source || "").split("#", 2);
  const m = /^script:(.*)$/.exec(id);
  const base = m ? `script @ ${m[1]}` : id;
  if (!label) return base;
  if (label === "viser") return `${base} (3D view click)`;
  return m ? `${label} @ ${m[1]}` : `${base} (${label})`;
}

// For the message bar: what kind of action it was; the log's row says who.
export function describeSource(source) {
  const label = (source || "").split("#", 2)[1];
  return label === "viser" ? "3D view click" : who(source);
}

export class EventLog {
  constructor() { this.seen = new Set(); }

  key(ev) { return `${ev.wall_s}|${ev.kind}|${ev.source}`; }

  add(ev, live = true) {
    if (HIDDEN.has(ev.kind)) return;
    const k = this.key(ev);
    if (this.seen.has(k)) return;
    this.seen.add(k);
    const li = document.createElement("li");
    li.className = SEVERITY[ev.kind] || "";
    li.dataset.kind = ev.kind;
    li.dataset.wall = String(ev.wall_s);
    const time = document.createElement("time");
    const d = new Date(ev.wall_s * 1000);
    time.textContent = d.toLocaleTimeString([], { hour12: false }) + `.${String(d.getMilliseconds()).padStart(3, "0")}`;
    const what = document.createElement("span");
    what.className = "what";
    const describe = DESCRIBE[ev.kind];
    what.textContent = describe ? describe(ev.data || {}) : `${ev.kind} ${JSON.stringify(ev.data || {})}`;
    const by = document.createElement("span");
    by.className = "who";
    by.textContent = who(ev.source);
    li.append(time, what, by);
    const list = $("log");
    // Newest first, by wall time: history may arrive after a few live events.
    let before = list.firstChild;
    while (before && Number(before.dataset.wall) > ev.wall_s) before = before.nextSibling;
    list.insertBefore(li, before);
    while (list.childElementCount > MAX_ROWS) list.lastChild.remove();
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
      for (const ev of rows) this.add(ev, false);
    } catch (_) { /* the live stream still fills the pane */ }
  }
}
