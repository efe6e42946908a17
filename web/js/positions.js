// Saved positions, kept on the console (GET /api/positions, PUT and DELETE
// /api/positions/{name}) and so shared by every page: name the current setpoint, "go"
// moves there (an ordinary move, admitted like any other), "×" forgets it. Another page's
// change shows here within a few seconds (the list is read again while the tab shows).

import { $, api, command, showMessage, fmt } from "./api.js";
import { who } from "./words.js";

const REFRESH_MS = 5000;
// As the server's (server/web_process/api/positions.py): said here in words first.
const NAME_RE = /^[\p{L}\p{N}_](?:[\p{L}\p{N}_ .()+-]{0,38}[\p{L}\p{N}_.()+-])?$/u;

export class Positions {
  constructor(status, jog) {
    this.status = status;
    this.jog = jog;
    this.list = [];
    this.shown = "";
  }

  async load() {
    try { this.list = await api("GET", "/api/positions"); } catch (_) { return; }
    this.show();
  }

  show() {
    const key = JSON.stringify(this.list);
    if (key === this.shown) return;
    this.shown = key;
    $("saved").replaceChildren(...this.list.map((p) => {
      const li = document.createElement("li");
      const text = document.createElement("span");
      text.textContent = `${p.name}: x ${fmt(p.x_um, 3)}, y ${fmt(p.y_um, 3)} µm, γ ${fmt(p.gamma_urad, 2)} µrad`;
      text.title = `saved by ${who(p.saved_by)}`;
      const go = document.createElement("button");
      go.textContent = "go";
      go.setAttribute("aria-label", `Go to ${p.name}`);
      const target = { x_um: p.x_um, y_um: p.y_um, gamma_urad: p.gamma_urad };
      go.addEventListener("click", () => this.jog.moveTo(target, `Going to ${p.name}`));
      const del = document.createElement("button");
      del.textContent = "×";
      del.setAttribute("aria-label", `Forget ${p.name}`);
      del.addEventListener("click", () => this.forget(p.name));
      li.append(text, go, del);
      return li;
    }));
  }

  async forget(name) {
    const r = await command("DELETE", `/api/positions/${encodeURIComponent(name)}`);
    if (r) showMessage(`Forgot "${name}"`, "info");
    this.load();
  }

  wire() {
    $("save-pos").addEventListener("submit", async (e) => {
      e.preventDefault();
      const form = e.target;
      const name = form.elements.name.value.trim();
      if (!NAME_RE.test(name)) {
        showMessage("Position name: 1 to 40 letters, digits, spaces or . ( ) + - _, starting with a letter or digit");
        return;
      }
      const s = this.status.snap;
      if (!s || this.status.stale) { showMessage("No live state: nothing to save"); return; }
      const { x_um, y_um, gamma_urad } = s.setpoint;
      const r = await command("PUT", `/api/positions/${encodeURIComponent(name)}`, { x_um, y_um, gamma_urad });
      if (!r) return;
      form.reset();
      showMessage(`Saved "${name}" for every page`, "info");
      this.load();
    });
    setInterval(() => { if (!document.hidden) this.load(); }, REFRESH_MS);
    document.addEventListener("visibilitychange", () => { if (!document.hidden) this.load(); });
    this.load();
  }
}
