// REST calls and the message bar. Every command goes through the same REST validation a
// script sees; the page never decides reachability itself. Requests name this page in
// X-Client, so the event log says who did what ("script:127.0.0.1#console").

export const $ = (id) => document.getElementById(id);

export class ApiError extends Error {
  constructor(status, text) { super(text); this.status = status; }
}

function describeError(status, data) {
  if (data && Array.isArray(data.detail)) { // FastAPI's 422: a list of field errors
    return data.detail.map((d) => {
      const where = (d.loc || []).filter((p) => p !== "body" && p !== "query").join(".");
      return where ? `${where}: ${d.msg}` : d.msg;
    }).join("; ");
  }
  if (data && typeof data.detail === "string") return data.detail;
  return `HTTP ${status}`;
}

export async function api(method, path, body) {
  const opt = { method, headers: { "X-Client": "console" }, credentials: "same-origin" };
  if (body !== undefined) {
    opt.headers["Content-Type"] = "application/json";
    opt.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, opt);
  } catch (err) {
    throw new ApiError(0, `the server did not answer (${err.message})`);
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

// The bar has a fixed slot under the header: a message never pushes the page down.
export function showMessage(text, kind = "error") {
  const box = $("message");
  box.textContent = text;
  box.className = `message ${kind} shown`;
  clearTimeout(showMessage.timer);
  showMessage.timer = setTimeout(() => { box.className = "message"; box.textContent = ""; },
    kind === "error" ? 10000 : 4000);
}

export function errorText(err) {
  const word = err instanceof ApiError ? (STATUS_WORDS[err.status] || `Error ${err.status}`) : "Error";
  return `${word}: ${err.message}`;
}

const refusalListeners = [];
export function onRefusal(fn) { refusalListeners.push(fn); }

export function showError(err) {
  const text = errorText(err);
  showMessage(text, "error");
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
