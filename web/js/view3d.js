// The embedded 3D view (viser's client in a same-origin iframe of /viser/).
// It is the heaviest thing on the page (WebGL, software-rendered on many lab PCs), so it
// can be hidden (unloaded: nothing drawn or sent), it is unloaded while the tab is hidden
// and loaded again when the tab shows, and it is reloaded when the console comes back
// after a restart instead of waiting out viser's own reconnect backoff.

import { $ } from "./api.js";

const HIDDEN_KEY = "microstage.view.hidden";
const TAB_HIDDEN_UNLOAD_MS = 2000;

export class View3D {
  constructor(jog, halt) {
    this.jog = jog;
    this.halt = halt;
    this.frame = $("view3d");
    this.loaded = false;
    this.userHidden = localStorage.getItem(HIDDEN_KEY) === "1";
    this.tabTimer = null;
    this.loads = 0;
  }

  url() { return `/viser/${location.search}`; } // the token, if any, travels along

  load() {
    if (this.userHidden || document.hidden) return;
    this.loads++;
    this.frame.src = this.url();
    this.loaded = true;
    this.showState();
  }

  unload(why) {
    if (!this.loaded) return;
    this.frame.src = "about:blank";
    this.loaded = false;
    this.showState(why);
  }

  showState(why = "") {
    const btn = $("view-toggle");
    btn.textContent = this.userHidden ? "Show 3D view" : "Hide 3D view";
    btn.setAttribute("aria-label", btn.textContent);
    this.frame.classList.toggle("off", !this.loaded);
    $("view-note").textContent = this.loaded ? "" : why;
  }

  wire() {
    $("view-toggle").addEventListener("click", () => {
      this.userHidden = !this.userHidden;
      localStorage.setItem(HIDDEN_KEY, this.userHidden ? "1" : "0");
      if (this.userHidden) this.unload("hidden: nothing is drawn or sent");
      else this.load();
    });
    document.addEventListener("visibilitychange", () => {
      clearTimeout(this.tabTimer);
      if (document.hidden) {
        this.tabTimer = setTimeout(() => this.unload("unloaded while the tab was hidden"), TAB_HIDDEN_UNLOAD_MS);
      } else if (!this.loaded) this.load();
    });
    this.frame.addEventListener("load", () => this.wireKeys());
    if (this.userHidden) this.showState("hidden: nothing is drawn or sent");
    else this.load();
  }

  // After a restart the page's stream is back: so is /viser/ (same process).
  onReconnect() { if (this.loaded) this.load(); }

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
