// The header and the Status panel: what the stage is, and what it is doing, per axis.
// Nothing here may outlive its truth: every state message redraws every pill and badge
// (on the next animation frame), and when the stream goes stale every badge turns grey
// ("unknown") and the readouts are struck through until fresh data arrives.

import { $, api, command, fmt, DIGITS } from "./api.js";
import { fmtTime, operatorText } from "./words.js";

const AXES = [["x", "x_um", DIGITS.um], ["y", "y_um", DIGITS.um], ["g", "gamma_urad", DIGITS.urad]];
const ONT_AXES = { x: "x", y: "y", g: "gamma" };
const ONT_MEANING = {
  open: "Open loop: on target means the strain gauges have reached the PZT targets "
    + "(the inner servo's error, mapped to x, y, γ, within the window for the settle time); "
    + "the eddy-current pose is not used, so the platform may still be off by the Jacobian's error.",
  closed: "Closed loop: on target means the eddy-current pose is within the window of the "
    + "setpoint for the settle time.",
};
const TOLERANCE_KEYS = { x: "tolerance_x_um", y: "tolerance_y_um", g: "tolerance_gamma_urad" };

/** The stage's state in a pill's words, and its class. */
export function stageWords(s) {
  if (!s.connected) return ["waiting for the stage", "unknown"];
  if (s.fault) return [`fault: ${operatorText(s.fault)}`, "bad"];
  if (s.halted) return ["halted", "bad"];
  if (s.owner) return [`held by ${operatorText(s.owner)}`, "warn"];
  return ["ready", "good"];
}

export class Status {
  constructor() {
    this.snap = null;
    this.limits = null; // stroke and voltage range, from /api/reach
    this.reach = null;
    this.reachKey = null;
    this.stale = true;
    this.health = null;
    this.window = null; // the on-target tolerances and settle window, from /api/controller
  }

  setPill(id, text, kind, title = text) {
    const el = $(id);
    if (el.textContent !== text) el.textContent = text;
    el.className = `pill ${kind}${id === "stagekind" ? " kind" : ""}`;
    el.title = title;
  }

  async loadHealth() {
    try {
      const h = await api("GET", "/api/health");
      this.health = h;
      const long = h.stage === "sim" ? "simulated stage" : `${h.stage.toUpperCase()} stage${h.identity ? `: ${h.identity}` : ""}`;
      // The header names the kind and the controller's model; the whole identity is its tooltip.
      const short = h.stage === "sim" ? "simulated stage" : `${h.stage.toUpperCase()} stage${shortIdentity(h.identity)}`;
      this.setPill("stagekind", short, h.stage === "sim" ? "sim" : "hw",
        `${long} (console ${h.version}, ${h.clock} clock)`);
      renderLearned(h.learned || {}, h.refusal || "");
    } catch (_) { /* the stream's state says the rest */ }
    this.loadWindow();
  }

  /** The servo switches: one per PZT, live only while halted or faulted (the console
   * refuses them otherwise, and says why). */
  wireServo() {
    for (let i = 0; i < 3; i++) {
      $(`svo-${i}`).addEventListener("click", async () => {
        const s = this.snap;
        if (!s) return;
        const on = !s.actuators.servo_on[i];
        await command("PUT", "/api/servo", { pzt: [i + 1], on });
      });
    }
  }

  async loadWindow() {
    try {
      const p = (await api("GET", "/api/controller")).parameters;
      this.window = p;
      for (const [a, , d] of AXES) {
        const unit = a === "g" ? "µrad" : "µm";
        $(`tol-${a}`).textContent = `± ${fmt(p[TOLERANCE_KEYS[a]], d)}`;
        $(`tol-${a}`).title = `on target: within ${fmt(p[TOLERANCE_KEYS[a]], d)} ${unit} for `
          + `${fmt(1e3 * p.settle_window_s, 0)} ms`;
      }
    } catch (_) { /* without it the row stays "—" */ }
  }

  onState(s) {
    this.snap = s;
    this.snapWall = Date.now() / 1000; // when it arrived: wall time to the loop's clock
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

  // Grey out everything the page can no longer vouch for; ``lost`` is the console itself
  // gone (else only the stage process behind it).
  markStale(stale, why = "", lost = true) {
    this.stale = stale;
    $("readouts").classList.toggle("stale", stale);
    if (!stale) { $("stale").textContent = ""; return; }
    $("stale").textContent = `stale: ${why} (since ${fmtTime(Date.now() / 1000)})`;
    this.setPill("conn", lost ? "disconnected" : "stage process away", "bad", why);
    this.setPill("ontarget", "unknown", "unknown");
    this.setPill("stagestate", "unknown", "unknown");
    this.setPill("stagekind", $("stagekind").textContent, "unknown", $("stagekind").title);
    $("loop-mode").textContent = "unknown";
    $("loop-toggle").setAttribute("aria-checked", "false");
    for (const [a] of AXES) this.badge(`ont-${a}`, "?", "unknown");
  }

  badge(id, text, kind) {
    const el = $(id);
    if (el.textContent !== text) el.textContent = text;
    el.className = `badge ${kind}`;
  }

  render() {
    const s = this.snap;
    if (!s || this.stale || !this.dirty) return;
    this.dirty = false;
    if (s.connected) this.setPill("conn", "connected", "good", "the console and the stage answer");
    else this.setPill("conn", "stage link lost", "bad", "the console answers; the stage does not (it reconnects by itself)");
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
    const [stage, kind] = stageWords(s);
    this.setPill("stagestate", stage, kind);
    const pill = $("stagekind");
    if (pill.classList.contains("unknown")) {
      this.setPill("stagekind", pill.textContent, pill.textContent.startsWith("simulated") ? "sim" : "hw", pill.title);
    }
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
      const svo = $(`svo-${i}`);
      const on = a.servo_on ? a.servo_on[i] : true;
      const text = on ? "on" : "off (voltage)";
      if (svo.textContent !== text) svo.textContent = text;
      svo.className = `svo ${on ? "on" : "off"}`;
      const switchable = s.connected && (s.halted || Boolean(s.fault));
      svo.disabled = !switchable;
      svo.title = switchable ? `switch the servo of PZT${i + 1} ${on ? "off" : "on"}`
        : `PZT${i + 1}'s servo is ${on ? "on" : "off"}; press HALT to switch it`;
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

// A controller's *IDN? ("Physik Instrumente, E-727, 0123456789, 01.02.03") is long; the
// header keeps its model (the second field) and the tooltip the whole of it.
function shortIdentity(identity) {
  if (!identity) return "";
  const parts = identity.split(",").map((p) => p.trim()).filter(Boolean);
  const model = parts.length > 1 ? parts[1] : parts[0];
  return `: ${model.length > 24 ? `${model.slice(0, 23)}…` : model}`;
}

// What a controller said of itself at connect, in a few lines an operator can read; the
// whole of it is in /api/health. A simulated stage says nothing here.
const LEARNED = [
  ["identity", "controller", (v) => v],
  ["servo_cycle_s", "servo cycle", (v) => `${fmt(v * 1e6, 0)} µs (${fmt(1 / v / 1e3, 0)} kHz)`],
  ["commands", "commands it lists", (v) => `${v.length}`],
  ["servo_switched_on", "servo found off, switched on", (v) => (v.length ? `axes ${v.join(", ")}` : "none")],
  ["slew_rate_um_per_ms", "slew-rate limit", (v) => Object.entries(v).map(([a, r]) => `${a}: ${fmt(r, 1)} µm/ms`).join(", ")],
  ["record", "its recorder", (v) => `${fmt(v.rate_hz / 1e3, 0)} kHz, trigger ${v.trigger}: ${v.why}`],
  ["degraded", "features degraded", (v) => (v.length ? v.map((d) => (typeof d === "string" ? d : JSON.stringify(d))).join("; ") : "none")],
  ["unsafe", "unsafe settings", (v) => (v.length ? v.map((d) => (typeof d === "string" ? d : JSON.stringify(d))).join("; ") : "none")],
  ["notes", "notes", (v) => (v.length ? v.join("; ") : "none")],
];

function renderLearned(learned, refusal) {
  const box = $("learned");
  const list = $("learned-list");
  if (!box || !list) return;
  const rows = LEARNED.filter(([k]) => learned[k] !== undefined);
  box.hidden = rows.length === 0 && !refusal;
  list.replaceChildren();
  const add = (term, text) => {
    const dt = document.createElement("dt");
    dt.textContent = term;
    const dd = document.createElement("dd");
    dd.textContent = text;
    list.append(dt, dd);
  };
  if (refusal) add("the console will not drive it", operatorText(refusal));
  for (const [k, term, show] of rows) {
    try { add(term, show(learned[k])); } catch (_) { add(term, JSON.stringify(learned[k])); }
  }
}
