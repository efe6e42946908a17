// The runs panel: every protocol with only its own fields, the run followed as it goes,
// its own table and plot (runplots.js), its CSV, and the past runs.

import { $, command, fmt, showMessage, DIGITS } from "./api.js";
import { fmtTime, operatorText, who } from "./words.js";
import { runWords } from "./log.js";
import { HEADS, plotRun, rowsOf } from "./runplots.js";

const POSE_KEYS = ["x_um", "y_um", "gamma_urad"];
const KIND_WORDS = { random_points: "Tables II/III", step: "step response", sweep: "Figure 5 sweep", calibrate: "calibration" };

// A calibrate run's held-out open-loop error, eq. 5 against the identified model.
export function validationText(v) {
  if (!v || !v.eq5 || !v.identified) return "";
  const pair = (k, d) => `${fmt(v.eq5[k], d)} → ${fmt(v.identified[k], d)}`;
  return `held-out open-loop error, eq. 5 → identified: x ${pair("x_um", DIGITS.um)} µm,`
    + ` y ${pair("y_um", DIGITS.um)} µm, γ ${pair("gamma_urad", DIGITS.urad)} µrad`;
}

// Each protocol's body from its own fieldset (the API refuses any other field: docs/api.md).
const BODY = {
  random_points: (f) => ({ kind: "random_points", n: Number(f.n.value), seed: Number(f.seed.value),
    loop: f.loop.value, settle_s: Number(f.settle_s.value), settle_timeout_s: Number(f.settle_timeout_s.value) }),
  step: (f) => ({ kind: "step", loop: f.loop.value, duration_s: Number(f.duration_s.value),
    desired: Object.fromEntries(POSE_KEYS.map((k) => [k, Number(f[k].value)])) }),
  sweep: (f) => ({ kind: "sweep", pzt: Number(f.pzt.value), stroke_um: Number(f.stroke_um.value),
    step_um: Number(f.step_um.value), readings: Number(f.readings.value) }),
  calibrate: (f) => ({ kind: "calibrate", design: f.design.value, model: f.model.value, seed: Number(f.seed.value),
    n_design: Number(f.n_design.value), n_holdout: Number(f.n_holdout.value) }),
};

export class Runs {
  constructor(clock, control = null) {
    this.clock = clock; // wall time -> loop time, for the recorder's window of a step run
    this.control = control;
    this.runId = null; this.timer = null;
    this.plots = [];
    this.plotted = null; // "id|status|points" of the run whose plot is drawn
    this.onFinished = [];
  }

  showKind(kind) {
    for (const fs of $("run-form").querySelectorAll("fieldset[data-kind]")) {
      const mine = fs.dataset.kind === kind;
      fs.hidden = !mine;
      fs.disabled = !mine; // a protocol's form never carries another's fields
    }
  }

  show(run) {
    const table = $("run-points");
    table.querySelector("thead").innerHTML = HEADS[run.kind] || "";
    table.querySelector("tbody").replaceChildren(...rowsOf(run).map((row) => {
      const tr = document.createElement("tr");
      for (const v of row) {
        const td = document.createElement("td");
        td.textContent = v;
        if (v === "—") td.className = "dash";
        tr.append(td);
      }
      return tr;
    }));
    const tables = $("run-tables");
    tables.classList.toggle("single", run.kind !== "random_points");
    $("run-means").hidden = run.kind !== "random_points";
    if (run.kind === "random_points") this.showMeans(run);
    const csv = $("run-csv");
    csv.href = `/api/runs/${run.id}/csv`;
    csv.download = `run-${run.id}.csv`;
    csv.hidden = false;
    const v = run.result && run.result.validation ? ` · ${validationText(run.result.validation)}` : "";
    $("run-status").textContent = `Run ${run.id} (${run.kind}: ${runWords(run.params)}): ${run.status}, `
      + `${run.points_done} point(s)` + (run.message ? ` — ${operatorText(run.message)}` : "") + v;
    $("run-cancel").disabled = run.status !== "running";
    this.plot(run);
    if (run.status !== "running") { clearInterval(this.timer); this.timer = null; }
  }

  showMeans(run) {
    for (const tr of $("run-means").querySelectorAll("tbody tr")) {
      const dof = tr.dataset.dof, digits = dof === "gamma_urad" ? DIGITS.urad : DIGITS.um;
      const tds = tr.querySelectorAll("td");
      ["open", "closed"].forEach((mode, j) => {
        const pick = (table) => (table && table[mode] ? fmt(table[mode][dof], digits) : "");
        tds[3 * j].textContent = pick(run.mean_abs_error);
        tds[3 * j + 1].textContent = pick(run.mean_true_abs_error);
        tds[3 * j + 2].textContent = pick(run.paper_mean_abs_error);
      });
    }
  }

  // Redrawn only when the run has changed: a finished step's trace is read once.
  async plot(run) {
    const key = `${run.id}|${run.status}|${run.points_done}`;
    if (key === this.plotted) return;
    if (run.kind === "step" && run.status === "running") return;
    this.plotted = key;
    this.plots = await plotRun($("run-plot"), run, this.clock, this.plots);
  }

  async fetch(id) {
    const run = await command("GET", `/api/runs/${id}`);
    if (run && run.id === this.runId) this.show(run);
    return run;
  }

  onEvent(ev) {
    if (ev.kind.startsWith("run_") && ev.data.run_id === this.runId) {
      clearTimeout(this.soon);
      this.soon = setTimeout(() => this.fetch(this.runId), 50);
    }
    if (ev.kind === "run_finished" || ev.kind === "run_started") this.list();
    if (ev.kind === "run_finished") for (const fn of this.onFinished) fn(ev.data);
  }

  follow(id) {
    this.runId = id;
    clearInterval(this.timer);
    this.fetch(id);
    this.timer = setInterval(() => this.fetch(id), 1000); // in case a stream event is missed
  }

  async list() {
    const runs = await command("GET", "/api/runs");
    if (!runs) return;
    this.past = runs;
    const me = this.control && this.control.me;
    const body = $("runs").querySelector("tbody");
    body.replaceChildren(...runs.map((r) => {
      const tr = document.createElement("tr");
      // n points per loop mode for Tables II/III; other protocols say only how many so far
      const done = r.kind === "random_points" ? `${r.points_done}/${r.n * (r.loop === "both" ? 2 : 1)}` : `${r.points_done}`;
      for (const v of [r.id, KIND_WORDS[r.kind] || r.kind, r.status, done, who(r.source, me), fmtTime(r.created_s)]) {
        const td = document.createElement("td"); td.textContent = v; tr.append(td);
      }
      tr.title = runWords(r.params);
      const td = document.createElement("td");
      const btn = document.createElement("button");
      btn.textContent = "show";
      btn.setAttribute("aria-label", `Show run ${r.id}`);
      btn.addEventListener("click", () => this.follow(r.id));
      td.append(btn);
      tr.append(td);
      return tr;
    }));
    for (const fn of this.onFinished) fn(null);
  }

  wire() {
    const form = $("run-form");
    form.elements.kind.addEventListener("change", () => this.showKind(form.elements.kind.value));
    this.showKind(form.elements.kind.value);
    form.addEventListener("submit", async (e) => {
      e.preventDefault();
      const kind = form.elements.kind.value;
      const fs = form.querySelector(`fieldset[data-kind="${kind}"]`);
      const bad = [...fs.querySelectorAll("input")].find((i) => !i.checkValidity() || i.value.trim() === "");
      if (bad) { showMessage(`${bad.getAttribute("aria-label")}: ${bad.validationMessage || "enter a number"}`); return; }
      const r = await command("POST", "/api/runs", BODY[kind](fs.elements));
      if (r) { this.follow(r.id); this.list(); }
    });
    $("run-cancel").addEventListener("click", () => {
      if (this.runId !== null) command("POST", `/api/runs/${this.runId}/cancel`);
    });
  }
}
