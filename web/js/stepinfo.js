// Step-response figures of one axis of a recorded move: settle time and overshoot.
// Settled: within the band around the final value from some time on, to the trace's end
// (the trace runs until on target plus a margin, so its end is the steady state).

/**
 * @param {number[]} t_s sample times
 * @param {number[]} y the response (e.g. measured x, µm)
 * @param {number} band half-width of the settle band, in y's unit
 * @returns {{step: number, final: number, settle_s: number|null, overshoot_pct: number|null,
 *            peak_t_s: number|null, peak: number|null}}
 */
export function stepInfo(t_s, y, band) {
  const n = Math.min(t_s.length, y.length);
  if (n < 2) return { step: 0, final: NaN, settle_s: null, overshoot_pct: null, peak_t_s: null, peak: null };
  const y0 = y[0], final = y[n - 1], step = final - y0;
  let last = -1; // last sample outside the band
  for (let i = 0; i < n; i++) if (Math.abs(y[i] - final) > band) last = i;
  const settle_s = last + 1 < n ? t_s[last + 1] - t_s[0] : null;
  if (Math.abs(step) <= band) return { step, final, settle_s: last < 0 ? 0 : settle_s, overshoot_pct: null, peak_t_s: null, peak: null };
  let k = 0; // the sample furthest beyond the final value, in the step's direction
  for (let i = 1; i < n; i++) if ((y[i] - y[k]) * Math.sign(step) > 0) k = i;
  const over = (y[k] - final) * Math.sign(step);
  return { step, final, settle_s, overshoot_pct: Math.max(0, (100 * over) / Math.abs(step)),
    peak_t_s: t_s[k] - t_s[0], peak: y[k] };
}
