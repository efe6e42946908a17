// The embedded 3D view (viser's client in a same-origin iframe of /viser/v/<key>/).
// It is the heaviest thing on the page (WebGL, software-rendered on many lab PCs), so it
// can be hidden (unloaded: nothing drawn or sent); while the tab is hidden its rate drops
// (the server sends this page's viewer a frame a second, found by the page's own view key:
// PUT /api/view/<key>), and it is live again the moment the tab shows, with no reload. It
// is reloaded when the console comes back after a restart instead of waiting out viser's
// own reconnect backoff.

import { $, api, ApiError } from "./api.js";

const HIDDEN_KEY = "microstage.view.hidden";
const TAB_RETRY_MS = 500; // the viewer connects a moment after the iframe loads
const TAB_RETRIES = 20;

// A key of this page's own (sessionStorage: per tab, kept across reloads of the tab).
function pageViewKey() {
  let key = sessionStorage.getItem("microstage.view.key");
  if (!key || !/^[A-Za-z0-9_-]{8,64}$/.test(key)) {
    const bytes = crypto.getRandomValues(new Uint8Array(12));
    key = btoa(String.fromCharCode(...bytes)).replace(/\+/g, "-").replace(/\//g, "_");
    sessionStorage.setItem("microstage.view.key", key);
  }
  return key;
}

export class View3D {
  constructor(jog, halt) {
    this.jog = jog;
    this.halt = halt;
    this.frame = $("view3d");
    this.loaded = false;
    this.userHidden = localStorage.getItem(HIDDEN_KEY) === "1";
    this.key = pageViewKey();
    this.tabTimer = null;
    this.tabSent = null; // the tab state the server has for this page's viewer
    this.suspended = false; // unloaded while the console was away, to load again with it
    this.loads = 0;
  }

  url() { return `/viser/v/${this.key}/${location.search}`; } // the token, if any, travels along

  // Tell the server whether this tab is hidden, until its viewer of this page answers
  // (it connects a moment after the iframe loads; after a restart it is a new viewer).
  async sendTab(tries = TAB_RETRIES) {
    clearTimeout(this.tabTimer);
    const hidden = document.hidden;
    if (!this.loaded || this.tabSent === hidden) return;
    try {
      await api("PUT", `/api/view/${this.key}`, { hidden });
      if (document.hidden === hidden) this.tabSent = hidden;
      else this.sendTab();
    } catch (err) {
      const later = err instanceof ApiError && (err.status === 404 || err.status === 0 || err.status >= 500);
      if (later && tries > 0) this.tabTimer = setTimeout(() => this.sendTab(tries - 1), TAB_RETRY_MS);
    }
  }

  load() {
    if (this.userHidden) return;
    this.loads++;
    this.tabSent = null;
    this.releaseGl();
    this.frame.src = this.url();
    this.loaded = true;
    this.showState();
  }

  // Navigating away from a live viewer tears its WebGL context down on the page's own
  // thread: 4.7-6.2 s of one task on SwiftShader (measured, Chromium 2026), the whole
  // console frozen. Losing the context first leaves nothing to tear down (no task over
  // 0.1 s). Only three.js's canvas: getContext on any other would create a context.
  releaseGl() {
    try {
      const canvas = this.frame.contentDocument && this.frame.contentDocument.querySelector("canvas[data-engine]");
      const gl = canvas && (canvas.getContext("webgl2") || canvas.getContext("webgl"));
      const lose = gl && gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
    } catch (_) { /* not loaded, or not ours: nothing to release */ }
  }

  unload(why) {
    if (!this.loaded) return;
    this.releaseGl();
    this.frame.src = "about:blank";
    this.loaded = false;
    this.showState(why);
  }

  showState(why = "") {
    const btn = $("view-toggle");
    btn.textContent = this.userHidden ? "Show 3D view" : "Hide 3D view";
    btn.setAttribute("aria-label", btn.textContent);
    this.frame.classList.toggle("off", !this.loaded);
    // Hidden by the operator, the view gives its space back to the other panels.
    $("top").classList.toggle("no-view", this.userHidden);
    $("view-note").textContent = this.loaded ? "" : why;
  }

  wire() {
    $("view-toggle").addEventListener("click", () => {
      this.userHidden = !this.userHidden;
      localStorage.setItem(HIDDEN_KEY, this.userHidden ? "1" : "0");
      if (this.userHidden) this.unload("hidden: nothing is drawn or sent");
      else this.load();
    });
    document.addEventListener("visibilitychange", () => this.sendTab());
    this.frame.addEventListener("load", () => {
      this.wireKeys();
      // A new viewer starts at its full rate: a tab hidden already says so once it is there.
      if (this.loaded && document.hidden) this.sendTab();
    });
    if (this.userHidden) this.showState("hidden: nothing is drawn or sent");
    else this.load();
  }

  // The console is gone: drop the view before viser's client handles its own lost socket
  // (seconds of a software-rendered page's thread); it comes back with the console.
  suspend() {
    if (!this.loaded) return;
    this.unload("the console is away: the 3D view comes back with it");
    this.suspended = true;
  }

  // This page's name changed: the view's clicks carry the name from its next connection.
  reloadForName() { if (this.loaded) this.load(); }

  // After a restart the page's stream is back: so is /viser/ (same process).
  onReconnect() {
    if (this.loaded || this.suspended) this.load();
    this.suspended = false;
  }

  // The same keys jog while the view has focus: captured before viser sees them, and a
  // held jog stops when it loses focus. Escape halts from inside the view too.
  wireKeys() {
    const win = this.frame.contentWindow;
    let same = false;
    try { same = Boolean(win) && win.location.origin === location.origin; } catch (_) { same = false; }
    if (!same || win.location.href === "about:blank") return;
    win.addEventListener("keydown", (e) => {
      if (e.key === "Escape") { this.halt(); return; }
      if (e.target && ["INPUT", "TEXTAREA", "SELECT"].includes(e.target.tagName)) return;
      this.jog.onPadKey(e);
      if (e.defaultPrevented) e.stopPropagation();
    }, true);
    win.addEventListener("keyup", (e) => { if (this.jog.hold && this.jog.hold.key === e.key) this.jog.stopHold(); }, true);
    win.addEventListener("blur", () => this.jog.stopHold());
  }
}
