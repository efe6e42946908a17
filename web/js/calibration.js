// The calibration in force, named in the header, and its versions: apply a finished
// calibrate run's model (POST /api/calibration {run_id}), make an earlier version or the
// paper's eq. 5 active again (POST /api/calibration/revert), from GET /api/calibration.
// Every page hears of a change through the "calibration" event and reloads.

import { $, api, command, showMessage } from "./api.js";
import { fmtTime, who } from "./words.js";
import { validationText } from "./runs.js";

const MODEL_WORDS = { linear: "linear", quadratic: "quadratic" };

/** The model in force, as the header names it. */
export function modelName(active, history) {
  if (active === "eq5" || active === null || active === undefined) return "eq. 5 (paper)";
  const v = (history || []).find((h) => h.version === active);
  return `v${active} ${v ? MODEL_WORDS[v.kind] || v.kind : ""}`.trim();
}

export class Calibration {
  constructor(control = null) {
    this.control = control;
    this.doc = null;
    this.onSwap = [];
  }

  async load() {
    try { this.doc = await api("GET", "/api/calibration"); } catch (_) { return; }
    this.render();
  }

  render() {
    const d = this.doc;
    const name = modelName(d.active, d.history);
    const pill = $("model-pill");
    pill.textContent = `model: ${name}`;
    pill.className = `pill ${d.active === "eq5" ? "unknown" : "hw"}`;
    pill.title = `The kinematic model in force: ${name} (kinematics version ${d.kinematics_version})`;
    $("cal-active").textContent = `in force: ${name}`;
    const me = this.control && this.control.me;
    const rows = [{ version: "eq5", kind: "linear (the paper's Jacobian)", source: "the paper", created_s: null, validation: null },
      ...[...d.history].reverse()];
    $("cal-versions").querySelector("tbody").replaceChildren(...rows.map((h) => {
      const tr = document.createElement("tr");
      const active = h.version === d.active;
      const cells = [h.version === "eq5" ? "eq. 5" : `v${h.version}`, h.kind || "—",
        h.version === "eq5" ? "the paper" : who(h.source, me),
        h.created_s ? fmtTime(h.created_s) : "—", validationText(h.validation).replace(/^held-out open-loop error, /, "") || "—"];
      for (const v of cells) { const td = document.createElement("td"); td.textContent = v; tr.append(td); }
      const td = document.createElement("td");
      if (active) td.textContent = "in force";
      else {
        const btn = document.createElement("button");
        btn.textContent = "make active";
        btn.setAttribute("aria-label", `Make ${cells[0]} active`);
        btn.addEventListener("click", () => this.revert(h.version));
        td.append(btn);
      }
      tr.append(td);
      return tr;
    }));
  }

  // The completed calibrate runs, newest first, to apply one's model.
  listRuns(runs) {
    const select = $("cal-form").elements.run_id;
    const done = (runs || []).filter((r) => r.kind === "calibrate" && r.status === "completed");
    const keep = select.value;
    select.replaceChildren(...done.map((r) => {
      const o = document.createElement("option");
      o.value = String(r.id);
      o.textContent = `run ${r.id}: ${r.params.design} design, ${r.params.model} model (${fmtTime(r.created_s)})`;
      return o;
    }));
    if (done.some((r) => String(r.id) === keep)) select.value = keep;
    $("cal-form").querySelector("button").disabled = !done.length;
  }

  async apply(runId) {
    const r = await command("POST", "/api/calibration", { run_id: runId });
    if (!r) return;
    const err = r.open_loop_error;
    const gain = err ? `; held-out open-loop error ${validationText({ eq5: err.before_eq5, identified: err.after }).replace(/^held-out open-loop error, /, "")}` : "";
    $("cal-status").textContent = `run ${runId}'s model is version ${r.active}, in force${gain}`;
    showMessage(`Calibration version ${r.active} in force: control, reach and the 3D view use it now`, "info");
    this.load();
  }

  async revert(version) {
    const r = await command("POST", "/api/calibration/revert", { version });
    if (!r) return;
    const name = version === "eq5" ? "the paper's eq. 5" : `version ${version}`;
    $("cal-status").textContent = `${name} is in force again`;
    showMessage(`Calibration: ${name} in force again`, "info");
    this.load();
  }

  onEvent(ev) {
    if (ev.kind !== "calibration") return;
    this.load();
    for (const fn of this.onSwap) fn(ev.data);
  }

  wire() {
    $("cal-form").addEventListener("submit", (e) => {
      e.preventDefault();
      const id = Number(e.target.elements.run_id.value);
      if (id) this.apply(id);
    });
  }
}

