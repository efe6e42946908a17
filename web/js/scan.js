// The scan panel: define a raster (or snake, spiral, Lissajous), verify it against the
// stage's limits (the limits used and the worst element), start and stop it, watch its
// progress, and plot each line's RMS tracking error with uPlot. Refusals are shown in
// words (each limit, the PZT or axis, where, and how many times slower the path fits).
// It builds its own DOM inside the element it is given and follows the /ws stream's
// scan_* events itself, so mounting it takes two lines (index.html, main.js).

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { api, command, showError, fmt } from "./api.js";

const FORM = `
  <h2 id="h-scan">Scan</h2>
  <form class="row" data-role="form">
    <label>pattern <select name="pattern" aria-label="Scan pattern">
      <option value="raster">raster</option><option value="snake">snake</option>
      <option value="spiral">spiral</option><option value="lissajous">Lissajous</option>
    </select></label>
    <label>centre x <input name="cx" type="number" step="any" value="0.52" aria-label="Scan centre x (µm)"></label>
    <label>y <input name="cy" type="number" step="any" value="0.88" aria-label="Scan centre y (µm)"></label>
    <label>γ <input name="gamma" type="number" step="any" value="-382.4" aria-label="Scan gamma (µrad)"></label>
    <label>size W <input name="w" type="number" step="any" min="0" value="10" aria-label="Scan width (µm)"></label>
    <label>H <input name="h" type="number" step="any" min="0" value="10" aria-label="Scan height (µm)"></label>
    <label>lines <input name="lines" type="number" min="1" value="100" aria-label="Scan lines"></label>
    <label>points/line <input name="ppl" type="number" min="1" value="100" aria-label="Points per line"></label>
    <label>lines/s <input name="rate" type="number" step="any" min="0" value="10" aria-label="Line rate (lines/s)"></label>
    <label>loop <select name="loop" aria-label="Scan loop">
      <option value="closed">closed</option><option value="open">open</option></select></label>
    <label><input name="ff" type="checkbox" checked aria-label="Feed-forward"> feed-forward</label>
    <button type="button" data-role="verify" aria-label="Verify scan">Verify</button>
    <button type="submit" aria-label="Start scan">Start scan</button>
    <button type="button" data-role="stop" aria-label="Stop scan" disabled>Stop</button>
  </form>
  <p data-role="verdict" aria-live="polite"></p>
  <ul data-role="violations" class="violations"></ul>
  <p data-role="progress" aria-live="polite"></p>
  <div data-role="plot" class="chart" aria-label="RMS tracking error per line"></div>
  <p data-role="files"></p>`;

const nm = (um) => (um === null || um === undefined ? "—" : fmt(um * 1e3, 1));

function limitsText(v) {
  const l = v.limits || {}, s = v.servo || {};
  const band = v.feedforward ? s.follow_band_hz : s.plain_band_hz;
  return `limits used: stroke ${fmt(l.stroke_min_um, 1)}…${fmt(l.stroke_max_um, 1)} µm, `
    + `${fmt(l.voltage_min_v, 0)}…${fmt(l.voltage_max_v, 0)} V, PZT ${fmt(l.pzt_velocity_um_s, 0)} µm/s, `
    + `${l.pzt_accel_um_s2 ? l.pzt_accel_um_s2.toExponential(2) : "—"} µm/s², ${fmt(l.amplifier_current_a, 2)} A, `
    + `servo band ${band ? band.map((b) => fmt(b, 0)).join("/") : "—"} Hz at ${fmt(v.rate_hz, 0)} Hz`
    + ` (${v.plan ? v.plan.method : "?"})`;
}

function worstText(w) {
  if (!w) return "";
  const where = w.where ? ` in the ${w.where.kind} of line ${w.where.line}` : "";
  const share = w.ratio === null || w.ratio === undefined ? "" : ` (${fmt(w.ratio * 100, 0)} % of its limit)`;
  return `worst: ${w.element} ${w.quantity} ${Number(w.value).toPrecision(4)} ${w.unit}${share}${where}`;
}

export class ScanPanel {
  constructor(root, stream) {
    this.root = root;
    root.innerHTML = FORM;
    this.el = (role) => root.querySelector(`[data-role="${role}"]`);
    this.scanId = null;
    this.plot = null;
    if (stream) stream.on("event", (ev) => this.onEvent(ev));
  }

  body(verifyOnly) {
    const f = this.el("form").elements, num = (name) => Number(f[name].value);
    return {
      pattern: f.pattern.value, center_um: [num("cx"), num("cy")], gamma_urad: num("gamma"),
      size_um: [num("w"), num("h")], lines: num("lines"), points_per_line: num("ppl"),
      line_rate_hz: num("rate"), loop: f.loop.value, feedforward: f.ff.checked,
      verify_only: verifyOnly,
    };
  }

  showVerdict(v) {
    const ok = v.ok;
    const scale = v.time_scale && v.time_scale > 1 ? `; it fits ${v.time_scale} times slower` : "";
    this.el("verdict").textContent = `${ok ? "Verified: the stage can follow this path" : "Refused"}`
      + `${ok ? "" : scale} (${fmt(v.duration_s, 2)} s). ${worstText(v.worst)}. ${limitsText(v)}`;
    this.el("verdict").className = ok ? "good" : "bad";
    this.el("violations").replaceChildren(...(v.violations || []).map((x) => {
      const li = document.createElement("li"); li.textContent = x.message; return li;
    }));
  }

  async verify() {
    try { this.showVerdict(await api("POST", "/api/scans", this.body(true))); }
    catch (err) { showError(err); }
  }

  async start() {
    try {
      const r = await api("POST", "/api/scans", this.body(false));
      this.follow(r.id);
    } catch (err) {
      if (err.data && err.data.verification) this.showVerdict(err.data.verification);
      showError(err);
    }
  }

  follow(id) {
    this.scanId = id;
    this.el("stop").disabled = false;
    this.el("files").replaceChildren();
    this.el("progress").textContent = `scan ${id}: starting`;
    this.fetch();
  }

  async fetch() {
    if (this.scanId === null) return;
    const s = await command("GET", `/api/scans/${this.scanId}`);
    if (s && s.id === this.scanId) this.show(s);
  }

  show(s) {
    const p = s.progress || {};
    const sum = s.summary;
    let text = `scan ${s.id} (${s.method || "…"} on ${s.stage}): ${s.status}`;
    if (s.status === "running" && p.phase) text += `, ${p.phase} ${fmt((p.fraction || 0) * 100, 0)} %, line ${p.line}`;
    if (sum) text += ` · RMS tracking error ${nm(sum.rms_measured_um)} nm measured, ${nm(sum.rms_true_um)} nm true; worst line ${nm(sum.max_line_rms_true_um ?? sum.max_line_rms_measured_um)} nm`;
    if (s.message) text += ` — ${s.message}`;
    this.el("progress").textContent = text;
    this.el("stop").disabled = s.status !== "running";
    if (s.status !== "running") {
      this.drawLines(s.lines || []);
      if (sum) this.links(s.id);
    }
  }

  links(id) {
    const mk = (href, label) => { const a = document.createElement("a"); a.href = href; a.textContent = label; a.download = ""; return a; };
    this.el("files").replaceChildren(mk(`/api/scans/${id}/csv`, "CSV"), " ", mk(`/api/scans/${id}/trace.h5`, "HDF5"));
  }

  drawLines(lines) {
    const box = this.el("plot");
    const x = lines.map((_, i) => i), meas = lines.map((l) => l.rms_measured_um * 1e3);
    const tru = lines.map((l) => (l.rms_true_um === null ? null : l.rms_true_um * 1e3));
    if (this.plot) { this.plot.setData([x, meas, tru]); return; }
    this.plot = new uPlot({
      width: Math.max(300, box.clientWidth || 460), height: 160,
      scales: { x: { time: false } },
      axes: [{ label: "line (in scan order)", size: 30, labelSize: 14, incrs: [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000] },
        { label: "RMS error (nm)", size: 50, labelSize: 14 }],
      legend: { live: false },
      series: [{}, { label: "measured (nm)", stroke: "#1f6fd1", value: (u, v) => (v == null ? "—" : fmt(v, 1)) },
        { label: "true (nm)", stroke: "#1a7f37", value: (u, v) => (v == null ? "—" : fmt(v, 1)) }],
    }, [x, meas, tru], box);
  }

  onEvent(ev) {
    if (!ev.kind.startsWith("scan_")) return;
    if (ev.kind === "scan_started" && this.scanId === null) { this.follow(ev.data.scan_id); return; }
    if (ev.data.scan_id !== this.scanId) return;
    if (ev.kind === "scan_progress") {
      this.el("progress").textContent = `scan ${this.scanId}: ${ev.data.phase} ${fmt(ev.data.fraction * 100, 0)} %, line ${ev.data.line}`;
    } else if (ev.kind === "scan_finished") {
      this.fetch();
    }
  }

  wire() {
    this.el("form").addEventListener("submit", (e) => { e.preventDefault(); this.start(); });
    this.el("verify").addEventListener("click", () => this.verify());
    this.el("stop").addEventListener("click", () => {
      if (this.scanId !== null) command("POST", `/api/scans/${this.scanId}/stop`);
    });
  }
}
