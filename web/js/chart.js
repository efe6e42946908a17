// The live error chart: |setpoint − measured| over the last 30 s, drawn by uPlot.
// Its history belongs to one server's clock: a restart (loop time going backwards) or a
// reconnect clears it, so nothing stale is drawn outside its frame.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { $ } from "./api.js";

const SPAN_S = 30;
const MAX_POINTS = 30 * 40; // 30 s at the stream's 30 Hz, with room

export class ErrorChart {
  constructor() {
    this.t = []; this.exy = []; this.eg = [];
    this.dirty = false;
    const box = $("chart");
    this.plot = new uPlot({
      width: Math.max(300, box.clientWidth || 460), height: 150,
      scales: { x: { time: false }, um: {}, urad: {} },
      axes: [
        { label: "t (s, loop time)", size: 30, labelSize: 14 },
        { scale: "um", label: "µm", size: 50, labelSize: 14 },
        { scale: "urad", side: 1, label: "µrad", size: 50, labelSize: 14, grid: { show: false } },
      ],
      series: [
        {},
        { label: "|e| x-y (µm)", scale: "um", stroke: "#1f6fd1", value: (u, v) => (v == null ? "—" : v.toFixed(3)) },
        { label: "|e| γ (µrad)", scale: "urad", stroke: "#e07b00", value: (u, v) => (v == null ? "—" : v.toFixed(2)) },
      ],
      legend: { live: false },
    }, [[], [], []], box);
    new ResizeObserver(() => this.plot.setSize({ width: Math.max(300, box.clientWidth), height: 150 })).observe(box);
  }

  clear() {
    this.t.length = 0; this.exy.length = 0; this.eg.length = 0;
    this.plot.setData([[], [], []]);
  }

  record(s) {
    if (!s.measured) return;
    const last = this.t.length ? this.t[this.t.length - 1] : -Infinity;
    if (s.t_s < last) this.clear(); // another server (or a restarted one): a new clock
    if (s.t_s === last) return;
    this.t.push(s.t_s);
    this.exy.push(Math.hypot(s.setpoint.x_um - s.measured.x_um, s.setpoint.y_um - s.measured.y_um));
    this.eg.push(Math.abs(s.setpoint.gamma_urad - s.measured.gamma_urad));
    let cut = 0;
    while (cut < this.t.length && (this.t[cut] < s.t_s - SPAN_S || this.t.length - cut > MAX_POINTS)) cut++;
    if (cut) { this.t.splice(0, cut); this.exy.splice(0, cut); this.eg.splice(0, cut); }
    this.dirty = true;
  }

  draw() {
    if (!this.dirty) return;
    this.dirty = false;
    const t1 = this.t[this.t.length - 1];
    this.plot.batch(() => {
      this.plot.setData([this.t, this.exy, this.eg]);
      this.plot.setScale("x", { min: t1 - SPAN_S, max: t1 });
    });
  }
}
