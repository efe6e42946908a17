// Rolling charts of the state stream, drawn by uPlot: the live position per axis (setpoint,
// measured, true) and the error chart of the Status panel. Time is in seconds before the
// newest state. Their history belongs to one server's clock: a restart (loop time going
// backwards) or a reconnect clears it, so nothing stale is drawn outside its frame.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { $ } from "./api.js";
import { AXES, ERROR_GAMMA, ERROR_XY, series } from "./signals.js";

const SPAN_S = 30;
const MAX_POINTS = 30 * 40; // 30 s at the stream's 30 Hz, with room
const DRAW_MS = 100; // redraw at most 10 times a second: the eye needs no more

/** One uPlot over the last SPAN_S seconds of loop time, fed one sample per state. */
export class Rolling {
  constructor(box, opts, pick) {
    this.box = box;
    this.pick = pick; // state -> [values] (one per series), or null to skip the state
    this.n = opts.series.length - 1;
    this.t = [];
    this.cols = Array.from({ length: this.n }, () => []);
    this.dirty = false;
    this.drawnMs = 0;
    this.height = opts.height;
    this.plot = new uPlot({ ...opts, width: this.width() }, [[], ...this.cols.map(() => [])], box);
    new ResizeObserver(() => this.plot.setSize({ width: this.width(), height: this.height })).observe(box);
  }

  width() { return Math.max(260, this.box.clientWidth || 420); }

  clear() {
    this.t.length = 0;
    for (const c of this.cols) c.length = 0;
    this.plot.setData([[], ...this.cols.map(() => [])]);
  }

  record(s) {
    const values = this.pick(s);
    if (!values) return;
    const last = this.t.length ? this.t[this.t.length - 1] : -Infinity;
    if (s.t_s < last) this.clear(); // another server (or a restarted one): a new clock
    if (s.t_s === last) return;
    this.t.push(s.t_s);
    values.forEach((v, i) => this.cols[i].push(v));
    let cut = 0;
    while (cut < this.t.length && (this.t[cut] < s.t_s - SPAN_S || this.t.length - cut > MAX_POINTS)) cut++;
    if (cut) { this.t.splice(0, cut); for (const c of this.cols) c.splice(0, cut); }
    this.dirty = true;
  }

  draw(nowMs = performance.now()) {
    if (!this.dirty || nowMs - this.drawnMs < DRAW_MS) return;
    this.dirty = false;
    this.drawnMs = nowMs;
    const t1 = this.t[this.t.length - 1];
    const ago = this.t.map((t) => t - t1);
    this.plot.batch(() => {
      this.plot.setData([ago, ...this.cols]);
      this.plot.setScale("x", { min: -SPAN_S, max: 0 });
    });
  }
}

const TIME_AXIS = { label: "time before now (s)", size: 34, labelSize: 14 };

/** The live position of one axis: setpoint, measured and (simulator) true. */
function axisPlot(box, ax) {
  const div = document.createElement("div");
  div.className = "plot";
  div.setAttribute("aria-label", `Live ${ax.name}`);
  box.append(div);
  const kinds = ["setpoint", "measured", "true"];
  return new Rolling(div, {
    title: `${ax.name} (${ax.unit})`, height: 170, scales: { x: { time: false } },
    axes: [TIME_AXIS, { label: ax.unit, size: 62, labelSize: 14 }],
    series: [{ label: "t (s)" }, ...kinds.map((k) => series(k, ax))],
    legend: { live: false },
  }, (s) => (s.measured ? kinds.map((k) => (s[k] ? s[k][ax.key] : null)) : null));
}

export class StripChart {
  constructor() {
    const box = $("strip");
    this.plots = AXES.map((ax) => axisPlot(box, ax));
  }

  record(s) { for (const p of this.plots) p.record(s); }
  draw(nowMs) { for (const p of this.plots) p.draw(nowMs); }
  clear() { for (const p of this.plots) p.clear(); }
}

/** |setpoint − measured| over the last 30 s: x-y in µm (left axis), γ in µrad (right). */
export class ErrorChart extends Rolling {
  constructor() {
    super($("chart"), {
      height: 150, scales: { x: { time: false }, um: {}, urad: {} },
      axes: [TIME_AXIS,
        { scale: "um", label: "|error| x-y (µm)", size: 56, labelSize: 14 },
        { scale: "urad", side: 1, label: "|error| γ (µrad)", size: 56, labelSize: 14, grid: { show: false } }],
      series: [{ label: "t (s)" },
        { label: "|setpoint − measured| x-y (µm)", scale: "um", stroke: ERROR_XY, value: (u, v) => (v == null ? "—" : v.toFixed(3)) },
        { label: "|setpoint − measured| γ (µrad)", scale: "urad", stroke: ERROR_GAMMA, value: (u, v) => (v == null ? "—" : v.toFixed(2)) }],
      legend: { live: false },
    }, (s) => (s.measured
      ? [Math.hypot(s.setpoint.x_um - s.measured.x_um, s.setpoint.y_um - s.measured.y_um),
        Math.abs(s.setpoint.gamma_urad - s.measured.gamma_urad)]
      : null));
  }
}
