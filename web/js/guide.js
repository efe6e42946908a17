// "What to do next", at the top of the side column, above the fold: how to recover after
// a HALT or a fault (what to press, and that taking control may be needed first), who
// holds the stage, and the first step off the rest corner. One sentence or two, from the
// live state, the control holder and the last halt seen.

import { $ } from "./api.js";
import { fmtTime, operatorText, who } from "./words.js";

const REST_URAD = 1.0; // within this of γ = 0 (and of x = y = 0) the stage is at rest
const REST_UM = 0.01;

export class Guide {
  constructor(status, control) {
    this.status = status;
    this.control = control;
    this.halt = null; // {source, wall_s} of the last halt, until a reset
    this.shown = "";
  }

  onEvent(ev) {
    if (ev.kind === "halt") this.halt = { source: ev.source, wall_s: ev.wall_s };
    if (ev.kind === "reset") this.halt = null;
  }

  // Taking control first, when someone else holds it: the recovery every operator can see.
  takeFirst() {
    const c = this.control;
    if (!c.heldByOther) return "";
    return ` ${who(c.holder)} holds control: press <b>Take control</b> first (they are told).`;
  }

  advice() {
    const st = this.status, s = st.snap, c = this.control;
    if (!s || st.stale) return ["bad", "No live state from the console: it reconnects by itself. Nothing shown is live until it does."];
    if (!s.connected) {
      return ["bad", "The stage does not answer (its link is lost); the console reconnects by itself. "
        + "Once it is back the stage stays halted: then press <b>Reset</b>."];
    }
    if (s.fault) {
      return ["bad", `Fault: ${escape(operatorText(s.fault))}. Motion is refused. Once the cause is fixed `
        + `press <b>Reset</b> in the header (the setpoint becomes where the stage stands).${this.takeFirst()}`];
    }
    if (s.halted) {
      const by = this.halt ? ` by ${escape(who(this.halt.source, c.me))} at ${fmtTime(this.halt.wall_s)}` : "";
      return ["bad", `Halted${by}. Motion is refused until <b>Reset</b> in the header; the setpoint `
        + `then becomes where the stage stands.${this.takeFirst()}`];
    }
    if (s.owner) {
      return ["warn", `${escape(operatorText(s.owner))} holds the stage until it ends: `
        + "<b>Cancel</b> it under Runs, or <b>HALT</b>."];
    }
    if (c.heldByOther) {
      return ["warn", `${escape(who(c.holder))} is in control: you can watch and HALT. `
        + "Press <b>Take control</b> to act (they are told)."];
    }
    const sp = s.setpoint;
    if (Math.abs(sp.gamma_urad) < REST_URAD && Math.abs(sp.x_um) < REST_UM && Math.abs(sp.y_um) < REST_UM) {
      return ["", "At rest every PZT sits at the bottom of its stroke, a corner of the workspace "
        + "where x-y jogs are refused: press <b>Move</b> below first (the form starts at mid-range γ)."];
    }
    return ["", ""];
  }

  render() {
    const [kind, html] = this.advice();
    const key = `${kind}|${html}`;
    if (key === this.shown) return;
    this.shown = key;
    const box = $("guide");
    box.className = `guide ${kind}`;
    box.innerHTML = html;
  }
}

function escape(text) {
  return String(text).replace(/[&<>"]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[ch]);
}
