// Each protocol's own table and plot, from its run (GET /api/runs/{id}): Tables II/III's
// errors per point, a step's response (from the recorder while it holds the run's time)
// and its figures, Figure 5 for a sweep (from the run's result), and a calibration's
// design and held-out poses with its validation. Units on every axis and legend.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { $, api, fmt, DIGITS } from "./api.js";
import { AXES, CAL_COLOR, LOOP_COLOR, series } from "./signals.js";
import { timePlot } from "./recorder.js";

const POSE_KEYS = ["x_um", "y_um", "gamma_urad"];
const cells = (pose, um) => POSE_KEYS.map((k, i) => fmt(pose && pose[k], i === 2 ? DIGITS.urad : um));
const POINTS = { paths: () => null, points: { show: true, size: 7 } };
const RING_S = 60; // the recorder keeps the last minute

function head(rows) {
  return rows.map((cols) => `<tr>${cols.map(([text, span]) => `<th${span ? ` colspan="${span}"` : ""}>${text}</th>`).join("")}</tr>`).join("");
}
const XYG = (unit) => [[`x ${unit}`], [`y ${unit}`], [`γ ${unit === "µm" ? "µrad" : unit}`]];

export const HEADS = {
  random_points: head([[["#"], ["loop"], ["desired", 3], ["measured", 3], ["|error| measured", 3], ["|error| true", 3]],
    [[""], [""], ...XYG("µm"), ...XYG("µm"), ...XYG("µm"), ...XYG("µm")]]),
  step: head([[["loop"], ["settle (ms)", 3], ["overshoot, true (%)", 3], ["final error", 3], ["on target (ms)"]],
    [[""], ["x"], ["y"], ["γ"], ["x"], ["y"], ["γ"], ["x µm"], ["y µm"], ["γ µrad"], [""]]]),
  sweep: head([[["#"], ["PZT target (µm)"], ["strain gauge (µm)"], ["measured", 3]], [[""], [""], [""], ...XYG("µm")]]),
  calibrate: head([[["series"], ["#"], ["PZT targets (µm)", 3], ["measured pose", 3]],
    [[""], [""], ["PZT1"], ["PZT2"], ["PZT3"], ...XYG("µm")]]),
};

/** The table rows of one run, in its protocol's columns. */
export function rowsOf(run) {
  const pts = run.points || [];
  if (run.kind === "random_points") {
    return pts.map((p) => [p.idx + 1, p.loop, ...cells(p.desired, 3), ...cells(p.measured, 3),
      ...cells(p.abs_error, 3), ...cells(p.true_abs_error, 4)]);
  }
  if (run.kind === "step") {
    return pts.map((p) => {
      const moved = (k) => (p.stepped ? p.stepped[k] : true);
      const dash = (k, v, scale, d) => (moved(k) && Number.isFinite(v) ? fmt(scale * v, d) : "—");
      return [p.loop, ...POSE_KEYS.map((k) => dash(k, p.settling_s && p.settling_s[k], 1e3, 1)),
        ...POSE_KEYS.map((k) => dash(k, p.overshoot_percent && p.overshoot_percent[k], 1, 1)),
        ...cells(p.final_error, 3), fmt(1e3 * p.on_target_s, 1)];
    });
  }
  if (run.kind === "sweep") {
    const i = (run.params && run.params.pzt ? run.params.pzt : 1) - 1;
    return pts.map((p) => [p.idx + 1, fmt(p.target_um && p.target_um[i], 3), fmt(p.l_um && p.l_um[i], 3), ...cells(p.pose, 3)]);
  }
  return pts.map((p) => [p.loop, p.idx + 1, ...(p.target_um || [null, null, null]).map((v) => fmt(v, 3)), ...cells(p.pose, 3)]);
}

function plotDiv(box, label) {
  const div = document.createElement("div");
  div.className = "plot";
  div.setAttribute("aria-label", label);
  box.append(div);
  return div;
}

function width(box) { return Math.max(260, Math.floor((box.clientWidth || 900) / 3) - 12); }

// Tables II/III: |error| per point, per axis, open and closed loop, measured and true.
function randomPoints(box, run) {
  const plots = [];
  const loops = ["open", "closed"].filter((m) => run.points.some((p) => p.loop === m));
  const n = Math.max(0, ...run.points.map((p) => p.idx + 1));
  const xs = Array.from({ length: n }, (_, i) => i + 1);
  for (const ax of AXES) {
    const ser = [], data = [xs];
    for (const m of loops) {
      for (const [which, key, fill] of [["measured", "abs_error", true], ["true", "true_abs_error", false]]) {
        const col = xs.map((i) => { const p = run.points.find((q) => q.loop === m && q.idx + 1 === i); return p && p[key] ? p[key][ax.key] : null; });
        data.push(col);
        ser.push({ label: `${m} loop, ${which} |error| ${ax.name} (${ax.unit})`, stroke: LOOP_COLOR[m], ...POINTS,
          points: { show: true, size: fill ? 7 : 6, fill: fill ? LOOP_COLOR[m] : "#fff" }, value: (u, v) => fmt(v, ax.digits + 1) });
      }
    }
    plots.push(new uPlot({ title: `|error| ${ax.name} (${ax.unit}) per point`, width: width(box), height: 210,
      scales: { x: { time: false, range: [0.5, n + 0.5] }, y: { distr: 3 } },
      axes: [{ label: "point", size: 34, labelSize: 14, incrs: [1, 2, 5, 10] }, { label: ax.unit, size: 62, labelSize: 14 }],
      series: [{ label: "point" }, ...ser], legend: { live: false } }, data, plotDiv(box, `Run errors ${ax.name}`)));
  }
  return plots;
}

// Figure 5: the pose against the swept PZT's strain-gauge extension, measured and eq. 5.
function sweep(box, run) {
  const r = run.result;
  if (!r || !r.l_um) return [];
  const i = r.pzt - 1;
  const order = r.l_um.map((l, k) => [l[i], k]).sort((a, b) => a[0] - b[0]).map(([, k]) => k);
  const xs = order.map((k) => r.l_um[k][i]);
  return AXES.map((ax) => new uPlot({
    title: `Figure 5: ${ax.name} (${ax.unit}) against PZT${r.pzt}`, width: width(box), height: 210,
    scales: { x: { time: false } },
    axes: [{ label: `PZT${r.pzt} extension, strain gauge (µm)`, size: 34, labelSize: 14 }, { label: ax.unit, size: 62, labelSize: 14 }],
    series: [{ label: "extension (µm)" }, series("measured", ax, POINTS), series("model", ax)],
    legend: { live: false },
  }, [xs, order.map((k) => r.measured[k][ax.key]), order.map((k) => r.model[k][ax.key])], plotDiv(box, `Figure 5 ${ax.name}`)));
}

// A calibration's design and held-out poses in the x-y plane (where the model was fitted
// and where it was checked).
function calibrate(box, run) {
  const sets = ["design", "holdout"].map((loop) => {
    const pts = run.points.filter((p) => p.loop === loop && p.pose).sort((a, b) => a.pose.x_um - b.pose.x_um);
    return [pts.map((p) => p.pose.x_um), pts.map((p) => p.pose.y_um)];
  });
  const data = uPlot.join(sets);
  const colour = CAL_COLOR;
  return [new uPlot({
    title: "Calibration poses, measured (x-y plane)", width: Math.max(320, width(box)), height: 260,
    scales: { x: { time: false } },
    axes: [{ label: "x (µm)", size: 34, labelSize: 14 }, { label: "y (µm)", size: 62, labelSize: 14 }],
    series: [{ label: "x (µm)" },
      ...["design", "holdout"].map((s) => ({ label: `${s === "design" ? "design point" : "held-out point"} y (µm)`,
        stroke: colour[s], ...POINTS, points: { show: true, size: 6, fill: colour[s] }, value: (u, v) => fmt(v, 3) }))],
    legend: { live: false },
  }, data, plotDiv(box, "Calibration poses"))];
}

// A step: the run's own time range from the recorder (it holds the last minute), with
// the figures in the table. Older runs say where their trace is instead.
async function step(box, run, clock) {
  if (!run.finished_s || !clock) return [];
  const ago = Date.now() / 1000 - run.finished_s;
  const note = document.createElement("p");
  note.className = "small";
  if (ago > RING_S - 1) {
    note.textContent = "Its trace has left the recorder (which keeps the last minute): "
      + `the figures are in the table; the whole trace is /api/runs/${run.id}/trace.h5.`;
    box.append(note);
    return [];
  }
  const until = clock.loopAt(run.finished_s) + 0.05;
  const since = clock.loopAt(run.created_s) - 0.05;
  const kinds = ["setpoint", "measured", "true"];
  const cols = ["t_s", ...AXES.flatMap((ax) => kinds.map((k) => `${k}_${ax.key}`))].join(",");
  let c;
  try {
    c = (await api("GET", `/api/recorder?since_s=${since.toFixed(4)}&until_s=${until.toFixed(4)}&columns=${cols}&format=json`)).columns;
  } catch (err) { note.textContent = `No trace from the recorder: ${err.message}`; box.append(note); return []; }
  const t = c.t_s || [];
  const ts = t.map((v) => v - (t[0] ?? 0));
  const plots = AXES.map((ax) => {
    const present = kinds.filter((k) => c[`${k}_${ax.key}`]);
    return timePlot(plotDiv(box, `Step ${ax.name}`), `step: ${ax.name} (${ax.unit})`, ax.unit, "s",
      present.map((k) => series(k, ax)), [ts, ...present.map((k) => c[`${k}_${ax.key}`])]);
  });
  note.textContent = "From the recorder, the run's time from its start: each loop mode steps from rest. "
    + "Settle and overshoot are the protocol's, on the true pose; — : the axis did not move.";
  box.append(note);
  return plots;
}

const PLOTS = { random_points: randomPoints, sweep, calibrate, step };

/** Draw ``run``'s own plot into ``box`` (replacing what was there); its uPlots. */
export async function plotRun(box, run, clock, old = []) {
  for (const p of old) p.destroy();
  box.replaceChildren();
  const make = PLOTS[run.kind];
  if (!make || !run.points || !run.points.length) return [];
  return make(box, run, clock);
}
