// Jogging, absolute and relative targets.
// One jog in flight at a time, so holding never floods the API. A repeat that finds one
// in flight is dropped; a fresh press is queued, so no key press is ever lost. A step
// that would cross the workspace's edge is shortened to end exactly on it (the range
// comes from GET /api/reach along that axis), so a held jog runs up to the limit.

import { $, api, ApiError, command, showError, showMessage, updateMessage, fmt, DIGITS } from "./api.js";

const STEPS_UM = [0.01, 0.1, 1, 5];
const STEPS_URAD = [1, 10, 100];
const HOLD_DELAY_MS = 400; // a press shorter than this is one step
const HOLD_PERIOD_MS = 120; // then one step per period while held
const KEY_JOGS = {
  ArrowRight: ["x", 1], ArrowLeft: ["x", -1], ArrowUp: ["y", 1], ArrowDown: ["y", -1],
  PageUp: ["gamma", 1], PageDown: ["gamma", -1],
};
const FIELD = { x: "x_um", y: "y_um", gamma: "gamma_urad" };
const AT_LIMIT = 1e-9; // closer than this to the edge counts as on it (as the server's check)

export class Jog {
  constructor(status) {
    this.status = status;
    this.stepUm = 0.1; this.stepUrad = 10;
    this.hold = null; this.busy = false; this.pressQueue = [];
    this.commanded = null; // the setpoint our last jog answered with
    this.announced = null; // {id, text}: the "Moving…" note of this page's last move
  }

  // The "Moving…" note says what happened to the move once the stream shows it: on
  // target, or stopped by a halt or fault; it never outlives its truth.
  onState(s) {
    const a = this.announced;
    if (!a || s.move_id < a.id) return;
    if (s.halted || s.fault) {
      this.announced = null;
      updateMessage(a.text, `Move ${a.id} stopped: the stage is ${s.fault ? "faulted" : "halted"}`, "error");
    } else if (s.on_target && s.move_id === a.id) {
      this.announced = null;
      updateMessage(a.text, `Move ${a.id} on target`, "info");
    } else if (s.move_id > a.id) {
      this.announced = null; // another move followed: its own note, if any, says the rest
    }
  }

  // --- the step ladders --------------------------------------------------------

  stepText() { return `${this.stepUm} µm · ${this.stepUrad} µrad`; }

  buildLadder(boxId, steps, unit, key) {
    const box = $(boxId);
    for (const v of steps) {
      const label = document.createElement("label");
      const input = document.createElement("input");
      input.type = "radio"; input.name = boxId; input.value = String(v);
      input.checked = v === this[key];
      input.setAttribute("aria-label", `step ${v} ${unit}`);
      input.addEventListener("change", () => this.setStep(key, v));
      label.append(input, ` ${v}`);
      box.append(label);
    }
  }

  setStep(key, value) {
    this[key] = value;
    const box = key === "stepUm" ? "steps-um" : "steps-urad";
    for (const input of $(box).querySelectorAll("input")) input.checked = Number(input.value) === value;
    $("step-now").textContent = this.stepText();
  }

  shiftStep(key, steps, by) {
    const i = Math.min(steps.length - 1, Math.max(0, steps.indexOf(this[key]) + by));
    this.setStep(key, steps[i]);
  }

  // --- one jog, clamped to the workspace's edge ---------------------------------

  async range(axis) {
    const r = await api("GET", "/api/reach");
    return { base: r.pose[FIELD[axis]], ax: r[FIELD[axis]] };
  }

  // Along its own axis the range does not move with the jog, so a hold asks once.
  async clampedStep(axis, step) {
    const hold = this.hold && this.hold.axis === axis ? this.hold : null;
    let base, ax;
    if (hold && hold.ax && this.commanded) {
      ({ ax } = hold);
      base = this.commanded[FIELD[axis]];
    } else {
      ({ base, ax } = await this.range(axis));
      if (hold) hold.ax = ax;
    }
    if (!ax) return { step, note: null }; // unreachable here: let the server say why
    const room = step > 0 ? ax.max - base : ax.min - base;
    if (Math.abs(room) <= AT_LIMIT || Math.abs(step) <= Math.abs(room)) {
      return { step, note: null };
    }
    const why = step > 0 ? ax.max_limit : ax.min_limit;
    const unit = axis === "gamma" ? "µrad" : "µm";
    const at = step > 0 ? ax.max : ax.min;
    const d = axis === "gamma" ? DIGITS.urad : DIGITS.um;
    return { step: room, note: `${axis} at its limit, ${fmt(at, d)} ${unit} (${why})` };
  }

  async jogOnce(axis, dir, press = false) {
    if (this.busy) {
      if (press && this.pressQueue.length < 10) this.pressQueue.push([axis, dir]);
      return;
    }
    this.busy = true;
    const wanted = dir * (axis === "gamma" ? this.stepUrad : this.stepUm);
    try {
      const { step, note } = await this.clampedStep(axis, wanted);
      const r = await api("POST", "/api/jog", { axis, step });
      this.commanded = r.setpoint;
      if (note) { this.stopHold(); showMessage(note, "info"); }
    } catch (err) {
      this.stopHold();
      this.pressQueue.length = 0;
      showError(err);
    } finally {
      this.busy = false;
    }
    const next = this.pressQueue.shift();
    if (next) this.jogOnce(next[0], next[1], true);
  }

  startHold(axis, dir, key = null) {
    this.stopHold();
    const hold = { axis, dir, key, timer: null };
    this.hold = hold;
    this.jogOnce(axis, dir, true);
    const repeat = () => {
      if (this.hold !== hold) return;
      this.jogOnce(axis, dir);
      hold.timer = setTimeout(repeat, HOLD_PERIOD_MS);
    };
    hold.timer = setTimeout(repeat, HOLD_DELAY_MS);
  }

  stopHold() {
    if (this.hold) clearTimeout(this.hold.timer);
    this.hold = null;
  }

  onPadKey(e) {
    const jog = KEY_JOGS[e.key];
    if (jog) {
      e.preventDefault(); // no scrolling, no radio changes
      if (!e.repeat) this.startHold(jog[0], jog[1], e.key); // our own repeat, not the OS's
      return;
    }
    const ladders = { "[": ["stepUm", STEPS_UM, -1], "]": ["stepUm", STEPS_UM, 1],
      "{": ["stepUrad", STEPS_URAD, -1], "}": ["stepUrad", STEPS_URAD, 1] };
    if (ladders[e.key]) {
      e.preventDefault();
      this.shiftStep(...ladders[e.key]);
    }
  }

  wirePad() {
    this.buildLadder("steps-um", STEPS_UM, "µm", "stepUm");
    this.buildLadder("steps-urad", STEPS_URAD, "µrad", "stepUrad");
    $("step-now").textContent = this.stepText();
    const pad = $("jogpad");
    for (const btn of pad.querySelectorAll("button[data-axis]")) {
      const axis = btn.dataset.axis;
      const dir = Number(btn.dataset.dir);
      btn.addEventListener("pointerdown", (e) => {
        if (e.button !== 0) return;
        btn.setPointerCapture(e.pointerId);
        this.startHold(axis, dir);
      });
      for (const t of ["pointerup", "pointercancel", "lostpointercapture"]) {
        btn.addEventListener(t, () => this.stopHold());
      }
      btn.addEventListener("click", (e) => { if (e.detail === 0) this.jogOnce(axis, dir, true); }); // Enter/Space
    }
    pad.addEventListener("keydown", (e) => this.onPadKey(e));
    pad.addEventListener("keyup", (e) => { if (this.hold && this.hold.key === e.key) this.stopHold(); });
    pad.addEventListener("focusout", (e) => { if (!pad.contains(e.relatedTarget)) this.stopHold(); });
    window.addEventListener("blur", () => this.stopHold());
    document.addEventListener("visibilitychange", () => { if (document.hidden) this.stopHold(); });
  }

  // --- absolute and relative targets ---------------------------------------------

  formPose(formId, blankIsZero = false) {
    const form = $(formId);
    const pose = {};
    for (const name of ["x_um", "y_um", "gamma_urad"]) {
      const raw = form.elements[name].value.trim();
      const v = raw === "" && blankIsZero ? 0 : Number(raw);
      if ((raw === "" && !blankIsZero) || !Number.isFinite(v)) {
        throw new ApiError(422, `${name}: enter a finite number`);
      }
      pose[name] = v;
    }
    return pose;
  }

  async moveTo(pose, what) {
    try {
      const r = await api("POST", "/api/move", { ...pose, wait: false });
      const text = `${what}: move ${r.move_id} to x ${fmt(pose.x_um, 3)} µm, y ${fmt(pose.y_um, 3)} µm, `
        + `γ ${fmt(pose.gamma_urad, 2)} µrad…`;
      showMessage(text, "info", 15000);
      this.announced = { id: r.move_id, text };
      return r;
    } catch (err) { showError(err); return null; }
  }

  wireTargets() {
    $("check").addEventListener("click", async () => {
      const out = $("check-result");
      try {
        const r = await api("POST", "/api/check", this.formPose("target"));
        const targets = r.targets_um.map((v) => v.toFixed(3)).join(", ");
        out.textContent = r.reachable ? `reachable: PZT targets ${targets} µm` : r.message;
        out.className = r.reachable ? "good" : "bad";
      } catch (err) { out.textContent = ""; showError(err); }
    });
    $("target").addEventListener("submit", (e) => {
      e.preventDefault();
      $("check-result").textContent = "";
      try { this.moveTo(this.formPose("target"), "Moving"); } catch (err) { showError(err); }
    });
    $("relative").addEventListener("submit", (e) => {
      e.preventDefault();
      const s = this.status.snap;
      if (!s || this.status.stale) { showMessage("No live state: cannot move relative to it"); return; }
      try {
        const d = this.formPose("relative", true);
        const sp = s.setpoint;
        this.moveTo({ x_um: sp.x_um + d.x_um, y_um: sp.y_um + d.y_um,
          gamma_urad: sp.gamma_urad + d.gamma_urad }, "Moving by");
      } catch (err) { showError(err); }
    });
  }

  // The form's γ starts at the middle of the γ range; after a calibration changes that
  // range, a γ still at the old middle follows it, and the page says so.
  async centreTarget(why = null) {
    const ws = await command("GET", "/api/workspace");
    if (!ws) return;
    const [lo, hi] = ws.gamma_range_urad;
    const field = $("target").elements.gamma_urad;
    const mid = (0.5 * (lo + hi)).toFixed(1);
    if (why && this.centred !== undefined && field.value !== this.centred) return;
    const changed = this.centred !== undefined && mid !== this.centred;
    field.value = mid;
    this.centred = mid;
    if (why && changed) showMessage(`${why}: the target's γ is now the middle of the new γ range, ${mid} µrad`, "info");
  }
}
