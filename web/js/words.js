// Words for operators. The server's texts are API texts: they name routes ("POST
// /api/reset to resume"), exception types and field names. The page says the same in an
// operator's words, names people as the event log does, and has one format of time.

export const AXIS_WORD = { x: "x", y: "y", gamma: "γ" };
export const FIELD_WORD = {
  x_um: "x (µm)", y_um: "y (µm)", gamma_urad: "γ (µrad)", n: "points", seed: "seed",
  settle_timeout_s: "settle timeout (s)", stroke_um: "stroke (µm)", step_um: "step (µm)",
  settle_s: "settle (s)", readings: "readings", duration_s: "duration (s)", name: "name",
  n_design: "design points", n_holdout: "held-out points", repeats: "repeats",
};

// Server phrases and what an operator presses instead; most specific first.
const PHRASES = [
  [/take control explicitly \(POST \/api\/control\/claim with force\) to act/g,
    "press Take control to act"],
  [/claim with force to take it/g, "press Take control to take it"],
  [/;? ?POST \/api\/reset to (resume|clear|reconnect)/g, "; press Reset to $1"],
  [/;? ?POST \/api\/reset first/g, "; press Reset first"],
  [/\(?(GET|POST|PUT|DELETE) \/api\/[^\s)]*\)?/g, ""],
  [/\bscript:([^\s#;,)]+)(#[^\s;,)]+)?/g, "a script at $1"],
  [/\brun:(\d+)/g, "run $1"],
  [/\blink to the controller lost\b/g, "the link to the controller was lost"],
];

// An exception's type name in front of its message says nothing to an operator.
const ERROR_TYPE = /^\s*[A-Z][A-Za-z]*(Error|Exception|Fault): /;

/** The server's text (a refusal, a fault, an acknowledgement) in an operator's words. */
export function operatorText(text) {
  let out = String(text ?? "").replace(ERROR_TYPE, "");
  for (const [re, words] of PHRASES) out = out.replace(re, words);
  out = out.replace(/\s+;/g, ";").replace(/;\s*;/g, ";").replace(/\s{2,}/g, " ").trim();
  return out.replace(/[;,]$/, "");
}

/** A 422's field path ("x_um", "desired.gamma_urad") in words with its unit. */
export function fieldWords(path) {
  return path.split(".").map((p) => FIELD_WORD[p] || p).join(" ");
}

const pad2 = (v) => String(v).padStart(2, "0");

/** Wall time (Unix s) as the page writes it everywhere: HH:MM:SS, with the date before it
 * when it is not today (YYYY-MM-DD HH:MM:SS), local time, 24 h. */
export function fmtTime(wall_s, now = new Date()) {
  const d = new Date(wall_s * 1000);
  const hms = `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
  const today = d.getFullYear() === now.getFullYear() && d.getMonth() === now.getMonth()
    && d.getDate() === now.getDate();
  return today ? hms : `${d.getFullYear()}-${pad2(d.getMonth() + 1)}-${pad2(d.getDate())} ${hms}`;
}

/** A duration for people: "0.34 s", "12 s", "3 min 05 s". */
export function fmtDuration(s) {
  if (!Number.isFinite(s) || s < 0) return "—";
  if (s < 10) return `${s.toFixed(2)} s`;
  if (s < 60) return `${Math.round(s)} s`;
  return `${Math.floor(s / 60)} min ${pad2(Math.round(s % 60))} s`;
}

// Sources name who did it (server/common/identity.py): an operator's name, or
// "script:ADDR", with "#label" after it (the client's X-Client: "console" for a page,
// "viser" for a 3D view click); or a part of the console itself.
const CONSOLE_PARTS = new Set(["loop", "stage", "store", "web"]);

/** Who, in words: "alice", "a script at 127.0.0.1", "bench (a script at …)", "run 3". */
export function who(source, me = null) {
  const [id, label] = String(source || "").split("#", 2);
  if (CONSOLE_PARTS.has(id)) return "the console";
  if (id === "this page") return "you";
  const run = /^run:(\d+)$/.exec(id);
  if (run) return `run ${run[1]}`;
  const script = /^script:(.*)$/.exec(id);
  let base = script ? (label === "console" ? `a page at ${script[1]}` : `a script at ${script[1]}`) : id;
  // Another client under the same identity (a labelled script on this PC) is not this page.
  if (me && id === me && (!label || label === "console" || label === "viser")) base += " (you)";
  if (!label || label === "console") return base;
  if (label === "viser") return `3D view click by ${base}`;
  return script ? `${label} (${base})` : `${base} (${label})`;
}

/** A sentence's first letter up, unless it starts with a name (names keep their case). */
export function cap(text) {
  return /^(a|an|the|you|run|your)\b/.test(text) ? text.charAt(0).toUpperCase() + text.slice(1) : text;
}

/** The identity in a source string, as control compares them. */
export function identityOf(source) { return String(source || "").split("#", 1)[0]; }
