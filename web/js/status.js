// The header and the Status panel: what the stage is, and what it is doing, per axis.
// Nothing here may outlive its truth: when the stream goes stale every badge turns grey
// ("unknown") and the readouts are struck through as stale until fresh data arrives.

import { $, api, fmt, DIGITS } from "./api.js";

const AXES = [["x", "x_um", DIGITS.um], ["y", "y_um", DIGITS.um], ["g", "gamma_urad", DIGITS.urad]];
const ONT_AXES = { x: "x", y: "y", g: "gamma" };
const ONT_MEANING = {
  open: "Open loop: on target means the strain gauges have reached the PZT targets "
    + "(the inner servo's error, mapped to x, y, γ, within tolerance for the settle time); "
    + "the eddy-current pose is not used, so the platform may still be off by the Jacobian's error.",
  closed: "Closed loop: on target means the eddy-current pose is within tolerance of the "
    + "setpoint for the settle time.",
};

export class Status {
  constructor() {
    this.snap = null;
    this.limits = null; // stroke and voltage range, from /api/reach
    this.reach = null;
    this.reachKey = null;
    this.stale = true;
  }

  setPill(id, text, kind) {
    const el = $(id);
    el.textContent = text;
    el.className = `pill ${kind}`;
  }

  async loadHealth() {
    try {
      const h = await api("GET", "/api/health");
      const id = h.identity ? `: ${h.identity}` : "";
      const text = h.stage === "sim" ? "simulated stage" : `${h.stage.toUpperCase()} stage${id}`;
      this.setPill("stagekind", text, h.stage === "sim" ? "sim" : "hw");
      $("stagekind").title = `server ${h.version}, ${h.clock} clock`;
    } catch (_) { /* the stream's state says the rest */ }
  }

  onState(s) {
    this.snap = s;
    this.dirty = true;
    if (this.stale) this.markStale(false);
    const key = `${s.setpoint.x_um},${s.setpoint.y_um},${s.setpoint.gamma_urad}`;
    if (key !== this.reachKey) { this.reachKey = key; this.loadReach(); }
  }

  async loadReach() {
    const asked = this.reachKey;
    try {
      const r = await api("GET", "/api/reach");
      this.limits = { stroke: r.stroke_um, volts: r.voltage_range_v };
      if (asked === this.reachKey) this.reach = r;
    } catch (_) { this.reach = null; }
  }

  // Grey out everything the page can no longer vouch for.
  markStale(stale, why = "") {
    this.stale = stale;
    $("readouts").classList.toggle("stale", stale);
    if (!stale) { $("stale").textContent = ""; return; }
    const at = new Date().toLocaleTimeString();
    $("stale").textContent = `stale: ${why} (since ${at})`;
    this.setPill("conn", "disconnected", "bad");
    this.setPill("ontarget", "unknown", "unknown");
    this.setPill("stagestate", "unknown", "unknown");
    this.setPill("stagekind", $("stagekind").textContent, "unknown");
    $("loop-mode").textContent = "unknown";
    for (const [a] of AXES) this.badge(`ont-${a}`, "?", "unknown");
  }

  badge(id, text, kind) {
    const el = $(id);
    el.textContent = text;
    el.className = `badge ${kind}`;
  }

  render() {
    const s = this.snap;
    if (!s || this.stale || !this.dirty) return;
    this.dirty = false;
    this.setPill("conn", "connected", "good");
    for (const [a, k, d] of AXES) {
      $(`sp-${a}`).textContent = fmt(s.setpoint[k], d);
      $(`me-${a}`).textContent = fmt(s.measured && s.measured[k], d);
      $(`tr-${a}`).textContent = fmt(s.true && s.true[k], d);
    }
    this.renderState(s);
    this.renderActuators(s);
    this.renderReach();
  }

  renderState(s) {
    const controlled = !s.halted && !s.fault && s.connected;
    // Halted or faulted, nothing is being servoed: no "moving" or "settling" to claim.
    if (!controlled) this.setPill("ontarget", "not servoing", "unknown");
    else if (s.on_target) this.setPill("ontarget", "on target", "good");
    else this.setPill("ontarget", s.moving ? `moving (move ${s.move_id})` : "settling", "warn");
    for (const [a] of AXES) {
      const ok = s.on_target_axes[ONT_AXES[a]];
      if (!controlled) this.badge(`ont-${a}`, "—", "unknown");
      else this.badge(`ont-${a}`, ok ? "on target" : "not yet", ok ? "good" : "warn");
    }
    $("ont-meaning").textContent = ONT_MEANING[s.loop] || "";
    const stage = !s.connected ? "disconnected" : s.fault ? `fault: ${s.fault}`
      : s.halted ? "halted" : s.owner ? `held by ${s.owner}` : "ready";
    this.setPill("stagestate", stage, !s.connected || s.fault || s.halted ? "bad" : s.owner ? "warn" : "good");
    const kind = $("stagekind");
    if (kind.classList.contains("unknown")) kind.className = `pill ${kind.textContent.startsWith("simulated") ? "sim" : "hw"}`;
    $("loop-mode").textContent = s.loop;
    $("loop-toggle").setAttribute("aria-checked", String(s.loop === "closed"));
  }

  renderActuators(s) {
    const a = s.actuators;
    const [lo, hi] = this.limits ? this.limits.stroke : [0, 1];
    const [vlo, vhi] = this.limits ? this.limits.volts : [null, null];
    for (let i = 0; i < 3; i++) {
      $(`at-${i}`).textContent = fmt(a.target_um[i], DIGITS.um);
      $(`as-${i}`).textContent = fmt(a.measured_um[i], DIGITS.um);
      $(`av-${i}`).textContent = fmt(a.voltage_v[i], DIGITS.v);
      const head = vlo === null ? null : Math.min(a.voltage_v[i] - vlo, vhi - a.voltage_v[i]);
      const hr = $(`hr-${i}`);
      hr.textContent = fmt(head, DIGITS.v);
      hr.className = head !== null && head < 0.1 * (vhi - vlo) ? "low" : "";
      const bar = $(`sb-${i}`);
      const frac = (v) => Math.min(1, Math.max(0, (v - lo) / (hi - lo)));
      bar.querySelector(".fill").style.width = `${100 * frac(a.measured_um[i])}%`;
      bar.querySelector(".tick").style.left = `${100 * frac(a.target_um[i])}%`;
      bar.classList.toggle("sat", Boolean(a.saturated[i]));
      bar.setAttribute("aria-valuemin", String(lo));
      bar.setAttribute("aria-valuemax", String(hi));
      bar.setAttribute("aria-valuenow", a.measured_um[i].toFixed(3));
      bar.title = `PZT${i + 1}: strain ${fmt(a.measured_um[i], 3)} µm, target `
        + `${fmt(a.target_um[i], 3)} µm, stroke ${lo}…${hi} µm`;
    }
  }

  renderReach() {
    const r = this.reach;
    for (const [a, k, d] of AXES) {
      const el = $(`rg-${a}`);
      const ax = r && r[k];
      el.textContent = ax ? `${fmt(ax.min, d)} … ${fmt(ax.max, d)}` : "—";
      el.title = ax ? `from here along ${k} (others held): min by ${ax.min_limit}, max by ${ax.max_limit}` : "";
    }
  }
}
