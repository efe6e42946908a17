// One colour per signal everywhere on the page (live strip chart, last move, recorder,
// run plots), and the units every axis and legend carries. The 3D view's legend uses the
// same words: setpoint green, measured orange, the true stage blue.

export const SIGNAL = {
  setpoint: { color: "#2e7d32", dash: [6, 3], word: "setpoint" },
  reference: { color: "#7b1fa2", dash: [2, 2], word: "reference (shaped)" },
  measured: { color: "#e07b00", dash: null, word: "measured (probes)" },
  estimate: { color: "#00838f", dash: null, word: "filtered estimate" },
  true: { color: "#1f6fd1", dash: null, word: "true (simulator)" },
  model: { color: "#555b66", dash: [4, 3], word: "model (eq. 5)" },
};

// The error chart's two signals and the three PZTs, each a colour of its own.
export const ERROR_XY = "#ad1457";
export const ERROR_GAMMA = "#6d4c41";
export const PZT_COLOR = ["#1565c0", "#ef6c00", "#2e7d32"];

export const AXES = [
  { axis: "x", key: "x_um", name: "x", unit: "µm", digits: 3 },
  { axis: "y", key: "y_um", name: "y", unit: "µm", digits: 3 },
  { axis: "gamma", key: "gamma_urad", name: "γ", unit: "µrad", digits: 2 },
];

/** A uPlot series for a signal of one axis: colour, dash and a legend with its unit. */
export function series(kind, ax, extra = {}) {
  const s = SIGNAL[kind];
  return {
    label: `${s.word} ${ax.name} (${ax.unit})`, stroke: s.color, dash: s.dash || undefined,
    width: kind === "measured" ? 1 : 1.5,
    value: (u, v) => (v == null ? "—" : v.toFixed(ax.digits)), ...extra,
  };
}

// A run's two loop modes, in its per-point plots.
export const LOOP_COLOR = { open: "#c2185b", closed: "#00796b" };

// A calibration's two sets of poses: where the model was fitted, where it was checked.
export const CAL_COLOR = { design: "#5e35b1", holdout: "#c49000" };
