// The error tables (Tables II/III) of a run, its CSV, and the past runs.

import { $, command, fmt, DIGITS } from "./api.js";

const POSE_KEYS = ["x_um", "y_um", "gamma_urad"];
// Fixed decimals per column: µm to the nm (true errors to 0.1 nm), µrad to 0.01.
const cells = (pose, um) => POSE_KEYS.map((k, i) => fmt(pose && pose[k], i === 2 ? DIGITS.urad : um));

export class Runs {
  constructor() { this.runId = null; this.timer = null; }

  show(run) {
    const body = $("run-points").querySelector("tbody");
    body.replaceChildren(...run.points.map((p) => {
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
    $("run-status").textContent = `run ${run.id}: ${run.status}, ${run.points_done} point(s)`
      + (run.message ? ` — ${run.message}` : "");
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
      const total = r.n * (r.loop === "both" ? 2 : 1); // n points per loop mode
      for (const v of [r.id, r.status, `${r.points_done}/${total}`, r.loop, r.seed, when]) {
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
      const body = { kind: "random_points", n: Number(f.n.value), seed: Number(f.seed.value), loop: f.loop.value };
      const r = await command("POST", "/api/runs", body);
      if (r) { this.follow(r.id); this.list(); }
    });
    $("run-cancel").addEventListener("click", () => {
      if (this.runId !== null) command("POST", `/api/runs/${this.runId}/cancel`);
    });
  }
}
