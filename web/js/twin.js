// The digital twin panel: what the stage reads less what its model predicts, per axis (the
// probes' residual as a pose), over the last 30 s, and a header pill that turns red with
// the alarm's signal and fault while the twin holds an alarm. Fed by polling the twin at
// 2 Hz (only the samples since the last poll); a twin_alarm event on the stream sets the
// pill at once, the next poll clears it once the twin has re-armed.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { $, api } from "./api.js";

const POLL_MS = 500;
const SPAN_S = 30;
const AXES = [
  { key: "x_um", name: "x", unit: "µm", digits: 3 },
  { key: "y_um", name: "y", unit: "µm", digits: 3 },
  { key: "gamma_urad", name: "γ", unit: "µrad", digits: 2 },
];
const SIGNAL_WORDS = { gauge: "strain gauge", probe: "probe", pzt: "actuator stroke", probes: "probes" };
const FAULT_WORDS = { step: "jump", drift: "drift", gain: "gain error" };
const STATE_WORDS = { off: "off", calibrating: "learning the stage", monitoring: "watching" };

/** "probe_2" → "probe 2", "stiffness" → "stiffness": words for operators. */
export function signalWords(signal) {
  const [kind, n] = signal.split("_");
  return n ? `${SIGNAL_WORDS[kind] || kind} ${n}` : signal;
}

/** The pill's text and class for the twin's state and its active alarms. */
export function twinPill(state, active) {
  if (active && active.length) {
    const a = active[0];
    const more = active.length > 1 ? ` (+${active.length - 1})` : "";
    return { text: `twin alarm: ${signalWords(a.signal)} ${FAULT_WORDS[a.fault] || a.fault}${more}`, cls: "bad" };
  }
  return { text: `twin: ${STATE_WORDS[state] || "unknown"}`, cls: state === "monitoring" ? "good" : "unknown" };
}

export class TwinPanel {
  constructor() {
    this.pill = $("twin-pill");
    this.stateText = $("twin-state");
    this.alarmsList = $("twin-alarms");
    this.t = [];
    this.cols = AXES.map(() => []);
    this.since = null;
    this.plots = AXES.map((ax, i) => this.makePlot($("twin-plots"), ax, i));
  }

  makePlot(box, ax) {
    const div = document.createElement("div");
    box.appendChild(div);
    const opts = {
      width: Math.max(260, Math.floor((box.clientWidth || 900) / 3) - 12), height: 160,
      scales: { x: { time: false } },
      series: [{ label: "t (s)" }, {
        label: `residual ${ax.name} (${ax.unit})`, stroke: "#c2185b", width: 1,
        value: (u, v) => (v == null ? "—" : v.toFixed(ax.digits)),
      }],
      axes: [{ label: "loop time (s)" }, { label: `${ax.name} (${ax.unit})` }],
    };
    return new uPlot(opts, [[], []], div);
  }

  wire() {
    this.poll();
    setInterval(() => this.poll(), POLL_MS);
  }

  async poll() {
    let body;
    try {
      body = await api("GET", this.since == null ? "/api/twin" : `/api/twin?since_s=${this.since}`);
    } catch (_) {
      return; // the stage is away: the connection pills say so
    }
    this.render(body);
  }

  render(body) {
    this.showPill(body.state, body.active);
    const cal = body.state === "calibrating" ? ` (it learns from ${body.calibration_s} s of normal moves)` : "";
    this.stateText.textContent = body.enabled ? `The twin is ${STATE_WORDS[body.state]}${cal}.` : "The twin is switched off.";
    this.alarmsList.textContent = body.recent.length
      ? body.recent.slice(-5).reverse().map((a) => `${a.t_s.toFixed(2)} s: ${signalWords(a.signal)} ${FAULT_WORDS[a.fault] || a.fault}`).join("; ")
      : "No alarms.";
    this.add(body.history);
  }

  showPill(state, active) {
    const { text, cls } = twinPill(state, active);
    if (this.pill.textContent !== text) this.pill.textContent = text;
    this.pill.className = `pill ${cls}`;
  }

  onEvent(ev) {
    if (ev.kind === "twin_alarm") this.showPill("monitoring", [ev.data]);
  }

  add(h) {
    if (!h.t_s.length) return;
    const last = this.t.length ? this.t[this.t.length - 1] : -Infinity;
    if (h.t_s[0] < last) { this.t.length = 0; for (const c of this.cols) c.length = 0; } // a new clock
    this.t.push(...h.t_s);
    AXES.forEach((ax, i) => this.cols[i].push(...h[ax.key]));
    this.since = this.t[this.t.length - 1];
    let cut = 0;
    while (cut < this.t.length && this.t[cut] < this.since - SPAN_S) cut++;
    if (cut) { this.t.splice(0, cut); for (const c of this.cols) c.splice(0, cut); }
    this.plots.forEach((p, i) => p.setData([this.t, this.cols[i]]));
  }
}
