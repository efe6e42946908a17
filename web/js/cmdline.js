// A command line in the manner of PI's GCS on the console's axes x, y and gamma (x, y in
// µm, gamma in µrad; 1, 2, 3 name them too): MOV, MVR, MOV?, POS?, ONT?, SVO?, STP (HLT),
// ERR?, HLP?. Each line is parsed here into the REST calls a script would make, and
// answered as a controller would: "axis=value" lines, nothing for a set command, an error
// code kept until ERR? reads it (and clears it). History with ↑ ↓; macros are buttons.

import { $, api, ApiError } from "./api.js";
import { operatorText } from "./words.js";

const AXIS = { x: "x", y: "y", gamma: "gamma", g: "gamma", "γ": "gamma", 1: "x", 2: "y", 3: "gamma" };
const FIELD = { x: "x_um", y: "y_um", gamma: "gamma_urad" };
const DIGITS = { x: 4, y: 4, gamma: 3 };
const ORDER = ["x", "y", "gamma"];
const KNOWN = new Set(["MOV", "MVR", "MOV?", "POS?", "ONT?", "SVO?", "STP", "HLT", "ERR?", "HLP?"]);
const HISTORY_KEY = "microstage.cmd.history";
const MACROS_KEY = "microstage.cmd.macros";
const MAX_HISTORY = 100;
const DEFAULT_MACROS = ["POS?", "MOV?", "ONT?", "SVO?", "ERR?", "MOV x 0 y 0 gamma -380"];
// GCS error codes (GCS.md) and their texts.
export const GCS_ERRORS = { 0: "no error", 1: "parameter syntax error", 2: "unknown command",
  5: "move not allowed now (servo off: halted, faulted, or someone else in control)",
  7: "position out of limits", 10: "controller was stopped by command", 15: "invalid axis identifier",
  17: "parameter out of range", 555: "no connection to the stage" };

class GcsError extends Error { constructor(code, text) { super(text); this.code = code; } }

/** Parse one line into {cmd, query, axes: [[axis, value|null]]}; GcsError for bad syntax. */
export function parse(line) {
  const words = line.trim().split(/\s+/).filter(Boolean);
  if (!words.length) return null;
  const cmd = words[0].toUpperCase();
  if (!KNOWN.has(cmd)) throw new GcsError(2, `${words[0]} is not a command here (HLP? lists them)`);
  const args = words.slice(1);
  const query = cmd.endsWith("?");
  const axes = [];
  if (query || cmd === "STP" || cmd === "HLT") {
    for (const a of args) {
      const axis = AXIS[a.toLowerCase()];
      if (!axis) throw new GcsError(15, `unknown axis "${a}": the axes are x, y, gamma`);
      axes.push([axis, null]);
    }
    return { cmd, query, axes };
  }
  if (args.length % 2) throw new GcsError(1, `${cmd} takes pairs of axis and value`);
  for (let i = 0; i < args.length; i += 2) {
    const axis = AXIS[args[i].toLowerCase()];
    if (!axis) throw new GcsError(15, `unknown axis "${args[i]}": the axes are x, y, gamma`);
    const v = Number(args[i + 1]);
    if (args[i + 1].trim() === "" || !Number.isFinite(v)) throw new GcsError(1, `"${args[i + 1]}" is not a number`);
    axes.push([axis, v]);
  }
  return { cmd, query, axes };
}

function codeOf(err) {
  if (err instanceof GcsError) return err.code;
  if (!(err instanceof ApiError)) return 1;
  if (err.status === 422) return 17;
  if (err.status === 0 || err.status === 503) return 555;
  if (err.status === 409) return err.data && err.data.violations && err.data.violations.length ? 7 : 5;
  return 5;
}

export class CommandLine {
  constructor(status) {
    this.status = status;
    this.error = 0;
    this.history = load(HISTORY_KEY, []);
    this.cursor = this.history.length;
  }

  print(text, cls = "") {
    const out = $("cmd-out");
    const line = document.createElement("div");
    if (cls) line.className = cls;
    line.textContent = text;
    out.append(line);
    while (out.childElementCount > 400) out.firstChild.remove();
    out.scrollTop = out.scrollHeight;
  }

  live() {
    const s = this.status.snap;
    if (!s || this.status.stale) throw new GcsError(555, "no live state from the console");
    return s;
  }

  perAxis(axes, value) {
    const list = axes.length ? axes.map(([a]) => a) : ORDER;
    return list.map((a) => `${a}=${value(a)}`);
  }

  async move(axes, relative) {
    if (!axes.length) throw new GcsError(1, "name at least one axis and its value");
    const sp = this.live().setpoint;
    const pose = { x_um: sp.x_um, y_um: sp.y_um, gamma_urad: sp.gamma_urad };
    for (const [a, v] of axes) pose[FIELD[a]] = relative ? pose[FIELD[a]] + v : v;
    await api("POST", "/api/move", { ...pose, wait: false });
    return [];
  }

  // One line's answer (lines of text); a set command answers nothing.
  async answer(p) {
    const s = () => this.live();
    switch (p.cmd) {
      case "MOV": return this.move(p.axes, false);
      case "MVR": return this.move(p.axes, true);
      case "MOV?": return this.perAxis(p.axes, (a) => s().setpoint[FIELD[a]].toFixed(DIGITS[a]));
      case "POS?": return this.perAxis(p.axes, (a) => (s().measured ? s().measured[FIELD[a]].toFixed(DIGITS[a]) : "nan"));
      case "ONT?": return this.perAxis(p.axes, (a) => Number(s().on_target_axes[a] && !s().halted && !s().fault));
      case "SVO?": return this.perAxis(p.axes, () => Number(s().loop === "closed" && !s().halted && !s().fault && s().connected));
      case "STP": case "HLT":
        await api("POST", "/api/halt");
        this.error = 10; // as a controller after a stop: drivers read it as success
        return [];
      case "ERR?": {
        const code = this.error;
        this.error = 0;
        return [String(code)];
      }
      case "HLP?": return [
        "MOV x 1 y 0.5 gamma -380   absolute move (µm, µrad); axes left out keep their setpoint",
        "MVR x 0.1                  relative move from the setpoint",
        "MOV? [axes]  setpoint      POS? [axes]  measured pose (eddy-current probes)",
        "ONT? [axes]  on target     SVO? [axes]  1: end-effector loop closed and servoing",
        "STP (HLT)    halt now      ERR?  last error code, cleared by reading it",
        "axes: x, y, gamma (or 1, 2, 3)"];
      default: throw new GcsError(2, `${p.cmd} is not a command here (HLP? lists them)`);
    }
  }

  async run(line) {
    const text = line.trim();
    if (!text) return;
    this.remember(text);
    this.print(`> ${text}`, "sent");
    try {
      const p = parse(text);
      for (const l of await this.answer(p)) this.print(l);
    } catch (err) {
      this.error = codeOf(err);
      const why = err instanceof ApiError ? operatorText(err.message) : err.message;
      this.print(`(error ${this.error}: ${GCS_ERRORS[this.error] || "error"}; ${why})`, "err");
    }
  }

  remember(text) {
    if (this.history[this.history.length - 1] !== text) this.history.push(text);
    this.history.splice(0, Math.max(0, this.history.length - MAX_HISTORY));
    this.cursor = this.history.length;
    localStorage.setItem(HISTORY_KEY, JSON.stringify(this.history));
  }

  recall(by) {
    const input = $("cmd-in");
    this.cursor = Math.min(this.history.length, Math.max(0, this.cursor + by));
    input.value = this.history[this.cursor] ?? "";
    input.setSelectionRange(input.value.length, input.value.length);
  }

  showMacros() {
    const saved = load(MACROS_KEY, []);
    const box = $("macros");
    box.replaceChildren();
    for (const m of [...DEFAULT_MACROS, ...saved]) {
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = m;
      b.setAttribute("aria-label", `Macro ${m}`);
      b.addEventListener("click", () => this.run(m));
      box.append(b);
      if (!saved.includes(m) || DEFAULT_MACROS.includes(m)) continue;
      const x = document.createElement("button");
      x.type = "button";
      x.className = "forget";
      x.textContent = "×";
      x.setAttribute("aria-label", `Forget macro ${m}`);
      x.addEventListener("click", () => {
        localStorage.setItem(MACROS_KEY, JSON.stringify(load(MACROS_KEY, []).filter((v) => v !== m)));
        this.showMacros();
      });
      box.append(x);
    }
  }

  wire() {
    const input = $("cmd-in");
    $("cmd-form").addEventListener("submit", (e) => {
      e.preventDefault();
      const line = input.value;
      input.value = "";
      this.run(line);
    });
    input.addEventListener("keydown", (e) => {
      if (e.key === "ArrowUp") { e.preventDefault(); this.recall(-1); }
      if (e.key === "ArrowDown") { e.preventDefault(); this.recall(1); }
    });
    $("cmd-save").addEventListener("click", () => {
      const m = input.value.trim();
      if (!m) return;
      const saved = load(MACROS_KEY, []);
      if (!saved.includes(m) && !DEFAULT_MACROS.includes(m)) localStorage.setItem(MACROS_KEY, JSON.stringify([...saved, m]));
      this.showMacros();
    });
    this.showMacros();
    this.print("Type HLP? for the commands. x, y in µm; gamma in µrad.");
  }
}

function load(key, fallback) {
  try { return JSON.parse(localStorage.getItem(key) || "null") ?? fallback; } catch (_) { return fallback; }
}
