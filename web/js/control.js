// Control: who holds it (the header's pill), this page's name, taking and giving it up.
// One operator is in control at a time (GET /api/control, POST /api/control/claim with
// name and force, POST /api/control/release, "control" events on /ws). A page acts under
// its name (X-Operator on every request); the claim also sets the name's cookie, which
// the 3D view's clicks carry, so the view is reloaded when the name changes.

import { $, api, setOperator, showError, showMessage } from "./api.js";
import { fmtTime, who } from "./words.js";

const NAME_KEY = "microstage.operator";
const NAME_RE = /^[A-Za-z0-9][A-Za-z0-9._-]{0,31}$/;

export class Control {
  constructor() {
    this.holder = null; // an identity, or null when free
    this.run = null; // "run:N" while a run holds the stage
    this.anonymous = null; // who the console takes this browser for without the name header
    this.name = localStorage.getItem(NAME_KEY) || null;
    if (this.name && !NAME_RE.test(this.name)) this.name = null;
    setOperator(this.name);
    this.lost = null; // {by, wall_s}: control was taken from this page
    this.events = 0; // control and run events seen, to tell a stale read from a fresh one
    this.listeners = [];
  }

  /** This page's identity as control compares them. */
  get me() { return this.name || this.anonymous; }
  get mine() { return this.holder !== null && this.holder === this.me; }
  get heldByOther() { return this.holder !== null && !this.mine; }

  onChange(fn) { this.listeners.push(fn); }

  async load() {
    // A control event that lands while this read is out is newer than its answer (the
    // read is sent when the stream goes live, as the events start): read again after it.
    for (let tries = 0; tries < 5; tries++) {
      const seen = this.events;
      let anon;
      try {
        anon = await api("GET", "/api/control", undefined, { anonymous: true });
      } catch (_) { return; }
      this.anonymous = anon.you;
      if (this.events !== seen) continue;
      this.holder = anon.holder;
      this.run = anon.run;
      break;
    }
    this.render();
  }

  onEvent(ev) {
    if (ev.kind === "control" || ev.kind.startsWith("run_")) this.events++;
    if (ev.kind === "control") {
      const d = ev.data || {};
      this.holder = d.holder ?? null;
      if (d.previous && d.previous === this.me && d.holder && d.holder !== this.me) {
        this.lost = { by: d.holder, wall_s: ev.wall_s };
        showMessage(`${who(d.holder)} took control from you at ${fmtTime(ev.wall_s)}: `
          + "your moves, jogs, loop switch and Reset are refused until you press Take control", "error", 0);
      }
      if (d.holder === this.me) {
        this.lost = null;
        // Taken by an action of this page (the first to act takes it): give the name's
        // cookie to this browser too, so the 3D view's clicks are this operator's.
        if (this.name && this.anonymous !== this.name) this.claim(false, true);
      }
      this.render();
    }
    if (ev.kind === "run_started" || ev.kind === "run_finished") this.load();
  }

  // Take control under the name in the form (with force: from whoever holds it, who is
  // told). ``quiet``: only to set the cookie, nothing to say.
  async claim(force = true, quiet = false) {
    const field = $("op-name");
    const name = quiet ? this.name : field.value.trim() || null;
    if (name !== null && !NAME_RE.test(name)) {
      showMessage("Your name: 1 to 32 letters, digits, '.', '_' or '-', starting with a letter or digit");
      return;
    }
    const before = this.anonymous;
    try {
      const r = await api("POST", "/api/control/claim", name ? { name, force } : { force });
      this.name = name;
      if (name) localStorage.setItem(NAME_KEY, name); else localStorage.removeItem(NAME_KEY);
      setOperator(name);
      this.holder = r.holder;
      this.anonymous = name || this.anonymous;
      this.lost = null;
      if (!quiet) showMessage(`You (${who(r.you)}) are in control`, "info");
    } catch (err) {
      if (!quiet) showError(err);
      return;
    }
    this.render();
    if (name && before !== name) for (const fn of this.listeners) fn("renamed");
  }

  async release() {
    try {
      const r = await api("POST", "/api/control/release");
      if (r.ok) { this.holder = null; showMessage("You gave up control", "info"); }
      else showMessage(`You do not hold control (${who(this.holder)} does)`, "info");
    } catch (err) { showError(err); }
    this.render();
  }

  wire() {
    const field = $("op-name");
    if (this.name) field.value = this.name;
    $("control-form").addEventListener("submit", (e) => { e.preventDefault(); this.claim(true); });
    $("release").addEventListener("click", () => this.release());
    field.addEventListener("input", () => this.render());
    $("control-pill").addEventListener("click", () => { field.scrollIntoView({ block: "nearest" }); field.focus(); });
    this.render();
  }

  render() {
    const pill = $("control-pill");
    const me = this.me;
    let text, kind;
    if (this.run) { text = `control: ${this.run.replace("run:", "run ")}`; kind = "warn"; }
    else if (this.holder === null) { text = "control: free"; kind = "unknown"; }
    else if (this.mine) { text = `control: you (${who(this.holder)})`; kind = "mine"; }
    else { text = `control: ${who(this.holder)}`; kind = "other"; }
    pill.textContent = text;
    pill.className = `pill ${kind}`;
    pill.title = `${text}. You are ${me ? who(me) : "unknown"}.`;
    const take = $("take");
    take.textContent = this.heldByOther ? `Take control from ${who(this.holder)}` : "Take control";
    take.setAttribute("aria-label", take.textContent);
    take.disabled = this.mine && (!$("op-name").value.trim() || $("op-name").value.trim() === this.name);
    $("release").disabled = !this.mine;
    $("control-note").textContent = this.note();
    for (const fn of this.listeners) fn("changed");
  }

  note() {
    const you = this.me ? `You are ${who(this.me)}${this.name ? "" : " (name this page to tell it from others)"}.` : "";
    if (this.mine) return `${you} You hold control.`;
    if (this.holder === null) return `${you} Nobody holds control: the first to act takes it.`;
    const lost = this.lost ? ` ${who(this.lost.by)} took it from you at ${fmtTime(this.lost.wall_s)}.` : "";
    return `${you} ${who(this.holder)} is in control: you can watch and HALT.${lost}`;
  }
}
