// The error tables (Tables II/III) of a run, its CSV, and the past runs.

import { $, command, fmt, DIGITS } from "./api.js";

const POSE_KEYS = ["x_um", "y_um", "gamma_urad"];
// Fixed decimals per column: µm to the nm (true errors to 0.1 nm), µrad to 0.01.
const cells = (pose, um) => POSE_KEYS.map((k, i) => fmt(pose && pose[k], i === 2 ? DIGITS.urad : um));

// A calibrate run's held-out open-loop error, eq. 5 against the identified model.
function resultText(run) {
  const v = run.result && run.result.validation;
  if (!v || !v.eq5 || !v.identified) return "";
  const pair = (k, d) => `${fmt(v.eq5[k], d)} → ${fmt(v.identified[k], d)}`;
  return ` · held-out open-loop error, eq. 5 → identified: x ${pair("x_um", DIGITS.um)} µm,`
    + ` y ${pair("y_um", DIGITS.um)} µm, γ ${pair("gamma_urad", DIGITS.urad)} µrad`;
}

export class Runs {
  constructor() { this.runId = null; this.timer = null; }

  show(run) {
    const body = $("run-points").querySelector("tbody");
    // The error table is Tables II/III's; other protocols' points are in their CSV and trace.
    const rows = run.kind === "random_points" ? run.points : [];
    body.replaceChildren(...rows.map((p) => {
      const tr = document.createElement("tr");
      const row = [p.idx + 1, p.loop, ...cells(p.desired, 3), ...cells(p.measured, 3),
        ...cells(p.abs_error, 3), ...cells(p.true_abs_error, 4)];
      for (const v of row) { const td = document.createElement("td"); td.textContent = v; tr.append(td); }
      return tr;
    }));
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
    const csv = $("run-csv");
    csv.href = `/api/runs/${run.id}/csv`;
    csv.download = `run-${run.id}.csv`;
    csv.hidden = false;
    $("run-status").textContent = `run ${run.id} (${run.kind}): ${run.status}, `
      + `${run.points_done} point(s)` + (run.message ? ` — ${run.message}` : "") + resultText(run);
    $("run-cancel").disabled = run.status !== "running";
    if (run.status !== "running") { clearInterval(this.timer); this.timer = null; }
  }

  async fetch(id) {
    const run = await command("GET", `/api/runs/${id}`);
    if (run && run.id === this.runId) this.show(run);
  }

  onEvent(ev) {
    if (ev.kind.startsWith("run_") && ev.data.run_id === this.runId) {
      clearTimeout(this.soon);
      this.soon = setTimeout(() => this.fetch(this.runId), 50);
    }
    if (ev.kind === "run_finished" || ev.kind === "run_started") this.list();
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
    const body = $("runs").querySelector("tbody");
    body.replaceChildren(...runs.map((r) => {
      const tr = document.createElement("tr");
      const when = new Date(r.created_s * 1000).toLocaleString();
      // n points per loop mode for Tables II/III; other protocols say only how many so far
      const done = r.kind === "random_points"
        ? `${r.points_done}/${r.n * (r.loop === "both" ? 2 : 1)}` : `${r.points_done}`;
      for (const v of [r.id, `${r.kind}: ${r.status}`, done, r.loop ?? "—", r.seed ?? "—", when]) {
        const td = document.createElement("td"); td.textContent = v; tr.append(td);
      }
      const td = document.createElement("td");
      const btn = document.createElement("button");
      btn.textContent = "show";
      btn.setAttribute("aria-label", `Show run ${r.id}`);
      btn.addEventListener("click", () => this.follow(r.id));
      td.append(btn);
      tr.append(td);
      return tr;
    }));
  }

  wire() {
    $("run-form").addEventListener("submit", async (e) => {
      e.preventDefault();
      const f = e.target.elements;
      const seed = Number(f.seed.value);
      // Each protocol takes its own fields (the API refuses any other): see docs/api.md.
      const body = {
        random_points: { kind: "random_points", n: Number(f.n.value), seed, loop: f.loop.value },
        sweep: { kind: "sweep", pzt: 1 },
        calibrate: { kind: "calibrate", design: "random", model: "quadratic", seed },
      }[f.kind.value];
      const r = await command("POST", "/api/runs", body);
      if (r) { this.follow(r.id); this.list(); }
    });
    $("run-cancel").addEventListener("click", () => {
      if (this.runId !== null) command("POST", `/api/runs/${this.runId}/cancel`);
    });
  }
}
