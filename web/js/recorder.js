// The "last move" plot and the recorder view, from the stage process's recorder:
//   GET /api/moves/{move_id}/trace -> {"move_id", "rate_hz", "columns": {"t_s": [...], ...}}
//   GET /api/recorder?since_s=&until_s=&columns=&format=json|csv
// Whether this server has the recorder is read from its OpenAPI document (a probe that
// 404s would log an error in every browser console); without it the panel says so and
// the rest of the page works on.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { $, api, ApiError, fmt, DIGITS } from "./api.js";
import { stepInfo } from "./stepinfo.js";

const AXES = [
  ["x", "x_um", "µm", DIGITS.um], ["y", "y_um", "µm", DIGITS.um], ["γ", "gamma_urad", "µrad", DIGITS.urad],
];
const KINDS = [["setpoint", "#2e7d32", [6, 3]], ["reference", "#7b1fa2", [2, 2]],
  ["measured", "#e07b00", null], ["true", "#1f6fd1", null]];
// The controller's on-target tolerances (sim/controller.py ControllerConfig.tolerance):
// the settle band is the wider of these and 2 % of the step.
const TOLERANCE = { x_um: 0.08, y_um: 0.04, gamma_urad: 0.45 };
const PZT_GROUP = ["target", "strain", "voltage"];
const NOT_AVAILABLE = "recorder not available on this server";

function isMissingRoute(err) {
  // FastAPI answers an unknown route with exactly {"detail": "Not Found"}.
  return err instanceof ApiError && err.status === 404 && err.message === "Not Found";
}

function markers(info, t0) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.lineWidth = 1;
    ctx.font = `${11 * devicePixelRatio}px sans-serif`;
    ctx.textAlign = "left"; // uPlot leaves its axes' alignment set
    ctx.textBaseline = "alphabetic";
    if (info.settle_s !== null) {
      const x = u.valToPos(t0 + info.settle_s, "x", true);
      ctx.strokeStyle = "#c62828";
      ctx.setLineDash([4, 3]);
      ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
      ctx.fillStyle = "#c62828";
      ctx.fillText(`settled ${(info.settle_s * 1e3).toFixed(1)} ms`, x + 4, u.bbox.top + 0.5 * u.bbox.height);
    }
    if (info.peak !== null && info.overshoot_pct > 0) {
      const y = u.valToPos(info.peak, "y", true);
      ctx.strokeStyle = "#555";
      ctx.setLineDash([1, 2]);
      ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
      ctx.fillStyle = "#333";
      const below = info.step < 0; // keep the label inside the frame, clear of the trace
      ctx.fillText(`overshoot ${info.overshoot_pct.toFixed(1)} %`, u.bbox.left + 0.45 * u.bbox.width,
        below ? y + 13 * devicePixelRatio : y - 4);
    }
    ctx.restore();
  };
}

function plotWidth(box) { return Math.max(260, Math.floor((box.clientWidth || 900) / 3) - 12); }

export class Recorder {
  constructor() {
    this.plots = [];
    this.recPlots = [];
    this.available = null; // unknown until the first answer
    this.shownMove = 0;
    this.pending = null;
  }

  note(text) { $("move-note").textContent = text; }

  // The console came back: a restarted stage numbers its moves from 1 again, so the move
  // shown may share its id with the next one. Forget it (the next settled move is
  // fetched, whatever its id) and say the plot shown is from before.
  forget() {
    if (this.shownMove) $("move-info").textContent += " (before the console restarted)";
    this.shownMove = 0;
    this.pending = null;
  }

  async probe() {
    try {
      const doc = await api("GET", "/openapi.json");
      const paths = Object.keys(doc.paths || {});
      this.available = paths.includes("/api/moves/{move_id}/trace");
      this.hasRing = paths.includes("/api/recorder");
    } catch (_) { this.available = null; return; }
    if (!this.available) this.note(NOT_AVAILABLE);
    else if (!this.shownMove) this.note("waiting for a move to settle");
  }

  // Called with every state: once a move is on target, fetch its trace (after the
  // recorder's margin), and only once per move.
  onState(s) {
    if (!this.available || s.move_id === this.shownMove || !s.on_target || !s.move_id) return;
    if (this.pending === s.move_id) return;
    this.pending = s.move_id;
    setTimeout(() => this.loadMove(s.move_id), 300);
  }

  async loadMove(id) {
    try {
      const tr = await api("GET", `/api/moves/${id}/trace`);
      this.available = true;
      this.shownMove = id;
      this.showMove(tr);
    } catch (err) {
      if (isMissingRoute(err)) { this.available = false; this.note(NOT_AVAILABLE); }
      else this.note(`move ${id}: no trace (${err.message})`);
    } finally {
      if (this.pending === id) this.pending = null;
    }
  }

  showMove(tr) {
    const c = tr.columns;
    const t = c.t_s;
    const box = $("move-plots");
    for (const p of this.plots) p.destroy();
    this.plots = [];
    box.replaceChildren();
    const figures = [];
    for (const [name, key, unit, d] of AXES) {
      const meas = c[`measured_${key}`] || c[`true_${key}`] || [];
      const step = Math.abs((meas[meas.length - 1] ?? 0) - (meas[0] ?? 0));
      const info = stepInfo(t, meas, Math.max(TOLERANCE[key], 0.02 * step));
      const series = [{}];
      const data = [t];
      for (const [kind, color, dash] of KINDS) {
        const col = c[`${kind}_${key}`];
        if (!col) continue;
        series.push({ label: kind, stroke: color, dash: dash || undefined, width: kind === "measured" ? 1.5 : 1,
          value: (u, v) => fmt(v, d) });
        data.push(col);
      }
      const div = document.createElement("div");
      div.className = "plot";
      div.setAttribute("aria-label", `Last move ${name}`);
      box.append(div);
      this.plots.push(new uPlot({
        title: `${name} (${unit})`, width: plotWidth(box), height: 200,
        scales: { x: { time: false } },
        axes: [{ label: "t (s)", size: 30, labelSize: 14 }, { size: 56 }],
        series, hooks: { draw: [markers(info, t[0])] }, legend: { live: false },
      }, data, div));
      const settle = info.settle_s === null ? "not settled" : `${(info.settle_s * 1e3).toFixed(1)} ms`;
      const over = info.overshoot_pct === null ? "—" : `${info.overshoot_pct.toFixed(1)} %`;
      figures.push(`${name}: settle ${settle}, overshoot ${over}`);
      div.dataset.settleS = info.settle_s === null ? "" : String(info.settle_s);
      div.dataset.overshootPct = info.overshoot_pct === null ? "" : String(info.overshoot_pct);
    }
    $("move-info").textContent = `move ${tr.move_id}, ${t.length} samples at ${tr.rate_hz} Hz`;
    this.note(`${figures.join("; ")}. Settled: within the wider of the on-target tolerance `
      + "and 2 % of the step (measured), to the trace's end.");
  }

  // --- the recorder view: a time range of the ring, plotted, and as a CSV download ---

  columnsFor(group) {
    if (group === "pzt") {
      return PZT_GROUP.flatMap((k) => [1, 2, 3].map((i) => `${k}_l${i}_${k === "voltage" ? "v" : "um"}`));
    }
    return AXES.flatMap(([, key]) => KINDS.map(([kind]) => `${kind}_${key}`));
  }

  async showRecorder(state) {
    const f = $("rec-form").elements;
    const span = Number(f.span_s.value);
    if (!state) { $("rec-status").textContent = "no live state: the range is relative to the loop's time"; return; }
    if (!(span > 0)) { $("rec-status").textContent = "span: enter a positive number of seconds"; return; }
    if (this.hasRing === false) { $("rec-status").textContent = NOT_AVAILABLE; return; }
    const until = state.t_s, since = until - span;
    const cols = ["t_s", ...this.columnsFor(f.group.value)].join(",");
    const q = `since_s=${since.toFixed(4)}&until_s=${until.toFixed(4)}&columns=${cols}`;
    const csv = $("rec-csv");
    try {
      const r = await api("GET", `/api/recorder?${q}&format=json`);
      this.plotRecorder(r.columns || r, f.group.value);
      csv.href = `/api/recorder?${q}&format=csv`;
      csv.download = `recorder-${since.toFixed(3)}-${until.toFixed(3)}.csv`;
      csv.hidden = false;
      $("rec-status").textContent = `${since.toFixed(3)} … ${until.toFixed(3)} s (loop time)`;
    } catch (err) {
      csv.hidden = true;
      $("rec-status").textContent = isMissingRoute(err) ? NOT_AVAILABLE : err.message;
    }
  }

  plotRecorder(c, group) {
    const box = $("rec-plots");
    for (const p of this.recPlots) p.destroy();
    this.recPlots = [];
    box.replaceChildren();
    const groups = group === "pzt"
      ? PZT_GROUP.map((k) => [k, [1, 2, 3].map((i) => `${k}_l${i}_${k === "voltage" ? "v" : "um"}`)])
      : AXES.map(([name, key]) => [name, KINDS.map(([kind]) => `${kind}_${key}`)]);
    const colors = ["#1f6fd1", "#e07b00", "#2e7d32", "#7b1fa2"];
    for (const [name, keys] of groups) {
      const present = keys.filter((k) => c[k]);
      if (!present.length) continue;
      const div = document.createElement("div");
      div.className = "plot";
      box.append(div);
      this.recPlots.push(new uPlot({
        title: name, width: plotWidth(box), height: 180, scales: { x: { time: false } },
        axes: [{ label: "t (s)", size: 30, labelSize: 14 }, { size: 56 }],
        series: [{}, ...present.map((k, i) => ({ label: k, stroke: colors[i % colors.length] }))],
        legend: { live: false },
      }, [c.t_s, ...present.map((k) => c[k])], div));
    }
  }
}
