// The "last move" plot and the recorder view, from the stage process's recorder:
//   GET /api/moves/{move_id}/trace -> {"move_id", "rate_hz", "columns": {"t_s": [...], ...}}
//   GET /api/recorder?since_s=&until_s=&columns=&format=json|csv
// Whether this server has the recorder is read from its OpenAPI document (a probe that
// 404s would log an error in every browser console); without it the panel says so and
// the rest of the page works on. Time runs from the move's command (or the window's
// start), colours are the page's one per signal, every axis and legend has its unit.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { $, api, ApiError, fmt } from "./api.js";
import { AXES, PZT_COLOR, series } from "./signals.js";
import { responseColumn, stepInfo } from "./stepinfo.js";

const KINDS = ["setpoint", "reference", "measured", "estimate", "true"];
// Until /api/controller answers: the controller's defaults (sim/controller_config.py).
const TOLERANCE = { x_um: 0.08, y_um: 0.04, gamma_urad: 0.45 };
const PZT_GROUP = [["target", "target (µm)", "um"], ["strain", "strain gauge (µm)", "um"], ["voltage", "voltage (V)", "v"]];
const NOT_AVAILABLE = "recorder not available on this server";

function isMissingRoute(err) {
  // FastAPI answers an unknown route with exactly {"detail": "Not Found"}.
  return err instanceof ApiError && err.status === 404 && err.message === "Not Found";
}

function markers(info) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.lineWidth = 1;
    ctx.font = `${11 * devicePixelRatio}px sans-serif`;
    ctx.textAlign = "left"; // uPlot leaves its axes' alignment set
    ctx.textBaseline = "alphabetic";
    if (info.settle_s !== null) {
      const x = u.valToPos(1e3 * info.settle_s, "x", true);
      ctx.strokeStyle = "#c62828";
      ctx.setLineDash([4, 3]);
      ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
      ctx.fillStyle = "#c62828";
      const right = x > u.bbox.left + 0.7 * u.bbox.width; // keep the label inside the frame
      ctx.textAlign = right ? "right" : "left";
      ctx.fillText(`settled ${(info.settle_s * 1e3).toFixed(1)} ms`, right ? x - 4 : x + 4, u.bbox.top + 0.5 * u.bbox.height);
      ctx.textAlign = "left";
    }
    if (info.peak !== null && info.overshoot_pct > 0) {
      const y = u.valToPos(info.peak, "y", true);
      ctx.strokeStyle = "#555";
      ctx.setLineDash([1, 2]);
      ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
      ctx.fillStyle = "#333";
      const below = info.step < 0;
      ctx.fillText(`overshoot ${info.overshoot_pct.toFixed(1)} %`, u.bbox.left + 0.45 * u.bbox.width,
        below ? y + 13 * devicePixelRatio : y - 4);
    }
    ctx.restore();
  };
}

function plotWidth(box) { return Math.max(260, Math.floor((box.clientWidth || 900) / 3) - 12); }

/** A uPlot of one axis against time from the start (ms or s), units on both axes. */
export function timePlot(div, title, unit, tUnit, seriesList, data, hooks = {}) {
  return new uPlot({
    title, width: plotWidth(div.parentElement), height: 210,
    scales: { x: { time: false } },
    axes: [{ label: `time from the start (${tUnit})`, size: 34, labelSize: 14 },
      { label: unit, size: 62, labelSize: 14 }],
    series: [{ label: `t (${tUnit})`, value: (u, v) => (v == null ? "—" : v.toFixed(tUnit === "ms" ? 1 : 3)) },
      ...seriesList],
    hooks, legend: { live: false },
  }, data, div);
}

export class Recorder {
  constructor(status = null) {
    this.status = status;
    this.plots = [];
    this.recPlots = [];
    this.available = null; // unknown until the first answer
    this.shownMove = 0;
    this.pending = null;
  }

  note(text) { $("move-note").textContent = text; }

  tolerance(key) {
    const p = this.status && this.status.window;
    const v = p && p[`tolerance_${key}`];
    return Number.isFinite(v) ? v : TOLERANCE[key];
  }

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
    const t0 = c.t_s[0];
    const tMs = c.t_s.map((t) => 1e3 * (t - t0));
    const box = $("move-plots");
    for (const p of this.plots) p.destroy();
    this.plots = [];
    box.replaceChildren();
    const figures = [];
    let basis = null;
    for (const ax of AXES) {
      const kind = responseColumn(c, ax.key);
      basis = basis || kind;
      const y = kind ? c[`${kind}_${ax.key}`] : [];
      const info = kind ? stepInfo(c.t_s, y, this.tolerance(ax.key)) : { moved: false, settle_s: null, overshoot_pct: null, peak: null };
      const present = KINDS.filter((k) => c[`${k}_${ax.key}`]);
      const div = document.createElement("div");
      div.className = "plot";
      div.setAttribute("aria-label", `Last move ${ax.name}`);
      box.append(div);
      this.plots.push(timePlot(div, `${ax.name} (${ax.unit})`, ax.unit, "ms",
        present.map((k) => series(k, ax)), [tMs, ...present.map((k) => c[`${k}_${ax.key}`])],
        { draw: [markers(info)] }));
      const settle = !info.moved ? "—" : info.settle_s === null ? "not settled" : `${(info.settle_s * 1e3).toFixed(1)} ms`;
      const over = !info.moved || info.overshoot_pct === null ? "—" : `${info.overshoot_pct.toFixed(1)} %`;
      figures.push(`${ax.name}: settle ${settle}, overshoot ${over}`);
      div.dataset.moved = String(info.moved);
      div.dataset.settleS = info.settle_s === null ? "" : String(info.settle_s);
      div.dataset.overshootPct = info.overshoot_pct === null ? "" : String(info.overshoot_pct);
    }
    $("move-info").textContent = `move ${tr.move_id}, ${c.t_s.length} samples at ${tr.rate_hz} Hz`;
    const on = basis === "true" ? "the simulator's true pose" : basis === "estimate" ? "the controller's filtered estimate" : "no response column";
    this.note(`${figures.join("; ")}. On ${on}, never single probe readings; settled: within the `
      + "wider of the on-target window and 2 % of the step, to the trace's end; — : the axis did not move.");
  }

  // --- the recorder view: a time range of the ring, plotted, and as a CSV download ---

  columnsFor(group) {
    if (group === "pzt") {
      return PZT_GROUP.flatMap(([k, , u]) => [1, 2, 3].map((i) => `${k}_l${i}_${u}`));
    }
    return AXES.flatMap((ax) => KINDS.map((kind) => `${kind}_${ax.key}`));
  }

  async showRecorder(state) {
    const f = $("rec-form").elements;
    const span = Number(f.span_s.value);
    if (!state) { $("rec-status").textContent = "no live state: the range is relative to the loop's time"; return; }
    if (!(span > 0 && span <= 60)) { $("rec-status").textContent = "span: enter 0.1 to 60 seconds"; return; }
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
      $("rec-status").textContent = `the last ${span} s (loop time ${since.toFixed(3)} … ${until.toFixed(3)} s)`;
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
    const t = c.t_s || [];
    const ts = t.map((v) => v - (t[0] ?? 0));
    const groups = group === "pzt"
      ? PZT_GROUP.map(([k, title, u]) => [title, u === "v" ? "V" : "µm", [1, 2, 3].map((i) => [`${k}_l${i}_${u}`,
        { label: `PZT${i} ${title}`, stroke: PZT_COLOR[i - 1], value: (_, v) => fmt(v, 3) }])])
      : AXES.map((ax) => [`${ax.name} (${ax.unit})`, ax.unit, KINDS.map((kind) => [`${kind}_${ax.key}`, series(kind, ax)])]);
    for (const [title, unit, cols] of groups) {
      const present = cols.filter(([k]) => c[k]);
      if (!present.length) continue;
      const div = document.createElement("div");
      div.className = "plot";
      box.append(div);
      this.recPlots.push(timePlot(div, title, unit, "s", present.map(([, s]) => s), [ts, ...present.map(([k]) => c[k])]));
    }
  }
}

