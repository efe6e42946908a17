// REST calls and the message bar. Every command goes through the same REST validation a
// script sees; the page never decides reachability itself. Requests say "X-Client:
// console" and, once this page has a name, "X-Operator: <name>", so the event log and
// control know which page did what.

import { fieldWords, operatorText } from "./words.js";

export const $ = (id) => document.getElementById(id);

export class ApiError extends Error {
  constructor(status, text) { super(text); this.status = status; }
}

let operatorName = null;
/** The name this page acts under (null: the server's own, ``script:<address>``). */
export function setOperator(name) { operatorName = name || null; }

function describeError(status, data) {
  if (data && Array.isArray(data.detail)) { // FastAPI's 422: a list of field errors
    return data.detail.map((d) => {
      const where = (d.loc || []).filter((p) => p !== "body" && p !== "query" && p !== "path").join(".");
      return where ? `${fieldWords(where)}: ${d.msg}` : d.msg;
    }).join("; ");
  }
  if (data && typeof data.detail === "string") return data.detail;
  return `HTTP ${status}`;
}

export async function api(method, path, body, { anonymous = false } = {}) {
  const opt = { method, headers: { "X-Client": "console" }, credentials: "same-origin" };
  if (operatorName && !anonymous) opt.headers["X-Operator"] = operatorName;
  if (body !== undefined) {
    opt.headers["Content-Type"] = "application/json";
    opt.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, opt);
  } catch (err) {
    throw new ApiError(0, `the console did not answer (${err.message})`);
  }
  const text = await resp.text();
  let data = text;
  try { data = text ? JSON.parse(text) : null; } catch (_) { /* plain text body */ }
  if (!resp.ok) {
    const e = new ApiError(resp.status, describeError(resp.status, data));
    e.data = data;
    throw e;
  }
  return data;
}

const STATUS_WORDS = { 0: "No connection", 401: "Not authorised", 404: "Not found",
  408: "Timed out", 409: "Refused", 422: "Invalid input", 503: "Stage unavailable" };

// The bar has a fixed slot under the header: a message never pushes the page down. A
// long one is cut to one line; "more" (or a click on it) shows all of it over the page.
export function showMessage(text, kind = "error", holdMs = null) {
  const box = $("message");
  box.querySelector(".text").textContent = text;
  box.title = text;
  box.className = `message ${kind} shown`;
  box.dataset.kind = kind;
  requestAnimationFrame(() => {
    const t = box.querySelector(".text");
    box.classList.toggle("long", t.scrollWidth > t.clientWidth + 1);
  });
  clearTimeout(showMessage.timer);
  const ms = holdMs ?? (kind === "error" ? 10000 : 4000);
  if (ms > 0) showMessage.timer = setTimeout(clearMessage, ms);
}

export function clearMessage() {
  const box = $("message");
  box.className = "message";
  box.querySelector(".text").textContent = "";
  box.title = "";
}

/** Replace the bar's text only if it still shows ``was`` (a move's "Moving…" note). */
export function updateMessage(was, text, kind = "info") {
  if ($("message").querySelector(".text").textContent === was) showMessage(text, kind);
}

export function wireMessage() {
  const box = $("message");
  const toggle = () => box.classList.toggle("open");
  box.querySelector(".more").addEventListener("click", toggle);
  box.querySelector(".close").addEventListener("click", clearMessage);
}

export function errorText(err) {
  const word = err instanceof ApiError ? (STATUS_WORDS[err.status] || `Error ${err.status}`) : "Error";
  return `${word}: ${operatorText(err.message)}`;
}

const refusalListeners = [];
export function onRefusal(fn) { refusalListeners.push(fn); }

export function showError(err) {
  showMessage(errorText(err), "error");
  if (err instanceof ApiError) for (const fn of refusalListeners) fn(err);
}

export async function command(method, path, body) {
  try { return await api(method, path, body); } catch (err) { showError(err); return null; }
}

// Fixed decimals per unit everywhere on the page: µm to the nm, µrad to 0.01.
export const DIGITS = { um: 3, urad: 2, v: 1 };
export function fmt(v, digits) {
  if (v === null || v === undefined || !Number.isFinite(Number(v))) return "—";
  const s = Number(v).toFixed(digits);
  return /^-0\.?0*$/.test(s) ? s.slice(1) : s; // no "-0.000"
}
