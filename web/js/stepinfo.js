// Step-response figures of one axis of a recorded move: settle time and overshoot.
// Settled: within the band around the final value from some time on, to the trace's end
// (the trace runs until on target plus a margin, so its end is the steady state). The
// figures are taken on a response that noise cannot fool (the simulator's true pose, or
// the controller's filtered estimate), never on single probe readings: a 25 nm probe
// noise on a 0.5 µm step reads as tens of percent of "overshoot".

const NONE = { step: 0, final: NaN, band: NaN, moved: false, settle_s: null, overshoot_pct: null, peak_t_s: null, peak: null };

/**
 * @param {number[]} t_s sample times
 * @param {number[]} y the response (e.g. true x, µm)
 * @param {number} tolerance the on-target window of this axis, in y's unit
 * @returns {{step: number, final: number, band: number, moved: boolean, settle_s: number|null,
 *            overshoot_pct: number|null, peak_t_s: number|null, peak: number|null}}
 *   The settle band is the wider of the window and 2 % of the step made. ``moved`` is
 *   false for an axis whose step is inside the band (a pure x move's y, a move to where
 *   the stage already was): no settle time or overshoot to speak of (the page shows "—").
 *   The step is the response's own, end minus start, never setpoint minus start: in open
 *   loop the platform stands off its setpoint by the Jacobian's error.
 */
export function stepInfo(t_s, y, tolerance) {
  const n = Math.min(t_s.length, y.length);
  if (n < 2) return NONE;
  const y0 = y[0], final = y[n - 1], step = final - y0;
  const band = Math.max(tolerance, 0.02 * Math.abs(step));
  if (Math.abs(step) <= band) return { ...NONE, step, final, band };
  let last = -1; // last sample outside the band
  for (let i = 0; i < n; i++) if (Math.abs(y[i] - final) > band) last = i;
  const settle_s = last + 1 < n ? t_s[last + 1] - t_s[0] : null;
  let k = 0; // the sample furthest beyond the final value, in the step's direction
  for (let i = 1; i < n; i++) if ((y[i] - y[k]) * Math.sign(step) > 0) k = i;
  const over = (y[k] - final) * Math.sign(step);
  return { step, final, band, moved: true, settle_s, overshoot_pct: Math.max(0, (100 * over) / Math.abs(step)),
    peak_t_s: t_s[k] - t_s[0], peak: y[k] };
}

/** Which recorded response the figures are taken on: true, else the filtered estimate. */
export function responseColumn(columns, key) {
  for (const kind of ["true", "estimate"]) {
    const col = columns[`${kind}_${key}`];
    if (col && col.length && col.every((v) => v !== null && Number.isFinite(v))) return kind;
  }
  return null;
}
