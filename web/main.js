// The operator console: live state from /ws, commands through the REST API.
// No build step: ES modules, one per panel, wired together here.

import { $, command, onRefusal, showMessage, wireMessage } from "./js/api.js";
import { Stream } from "./js/stream.js";
import { Status } from "./js/status.js";
import { Control } from "./js/control.js";
import { Guide } from "./js/guide.js";
import { ErrorChart, StripChart } from "./js/strip.js";
import { Jog } from "./js/jog.js";
import { Positions } from "./js/positions.js";
import { Recorder } from "./js/recorder.js";
import { EventLog } from "./js/log.js";
import { Runs } from "./js/runs.js";
import { Calibration } from "./js/calibration.js";
import { CommandLine } from "./js/cmdline.js";
import { ScanPanel } from "./js/scan.js";
import { View3D } from "./js/view3d.js";
import { TwinPanel } from "./js/twin.js";
import { operatorText, who } from "./js/words.js";

async function halt() {
  if (await command("POST", "/api/halt")) showMessage("Halted: motion is refused until Reset", "error");
}

function wireHeader(status) {
  $("halt").addEventListener("click", halt);
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") halt(); });
  $("reset").addEventListener("click", async () => {
    if (await command("POST", "/api/reset")) showMessage("Reset: the setpoint is where the stage stands", "info");
  });
  $("loop-toggle").addEventListener("click", async () => {
    const s = status.snap;
    if (!s || status.stale) { showMessage("No live state: the loop mode is unknown"); return; }
    const mode = s.loop === "closed" ? "open" : "closed";
    const ok = await command("PUT", "/api/loop", { mode });
    if (ok) showMessage(`End-effector loop ${mode}`, "info");
  });
}

// Wall time to the loop's clock, from the newest state and when it arrived.
function loopClock(status) {
  return { loopAt: (wall_s) => (status.snap ? status.snap.t_s - (status.snapWall - wall_s) : NaN) };
}

function onEvent(ui, ev) {
  const { log, runs, control, guide, calibration, twin } = ui;
  log.add(ev);
  twin.onEvent(ev);
  runs.onEvent(ev);
  control.onEvent(ev);
  guide.onEvent(ev);
  calibration.onEvent(ev);
  // The device may have been replaced or learned anew: what the header and Status say of it.
  if (ev.kind === "reconnected" || ev.kind === "stage_restarted") ui.status.loadHealth();
  const me = control.me;
  // A fault stays in the bar until dismissed (or the next message): it must not be missed.
  if (ev.kind === "fault") showMessage(`Fault: ${operatorText(ev.data.message)}. Press Reset once the cause is fixed`, "error", 0);
  if (ev.kind === "refused") showMessage(`Refused (${who(ev.source, me)}): ${operatorText(ev.data.reason)}`);
  if (ev.kind === "storage_fault") showMessage(`Storage failing, nothing is being recorded: ${operatorText(ev.data.message)}`);
  if (ev.kind === "halt" && ev.source.split("#")[0] !== me) showMessage(`${who(ev.source, me)} pressed HALT`);
  if (ev.kind === "control" && ev.data.forced && ev.data.previous !== me) {
    showMessage(`${who(ev.data.holder, me)} took control from ${who(ev.data.previous, me)}`, "info");
  }
}

function start() {
  wireMessage();
  const stream = new Stream();
  const status = new Status();
  const control = new Control();
  const guide = new Guide(status, control);
  const chart = new ErrorChart();
  const strip = new StripChart();
  const jog = new Jog(status);
  const positions = new Positions(status, jog);
  const recorder = new Recorder(status);
  const log = new EventLog(control);
  const runs = new Runs(loopClock(status), control);
  const calibration = new Calibration(control);
  const cmd = new CommandLine(status);
  const view = new View3D(jog, halt);
  const twin = new TwinPanel();
  const ui = { stream, status, control, guide, chart, strip, jog, positions, recorder, log, runs, calibration, cmd, view, twin };
  window.consoleUi = ui; // for tests and the devtools

  wireHeader(status);
  control.wire();
  status.wireServo();
  jog.wirePad();
  jog.wireTargets();
  positions.wire();
  runs.wire();
  calibration.wire();
  cmd.wire();
  new ScanPanel($("scan-panel"), stream).wire();
  view.wire();
  twin.wire();
  onRefusal((err) => log.local(err));
  control.onChange((what) => { if (what === "renamed") view.reloadForName(); else guide.render(); });
  runs.onFinished.push(() => calibration.listRuns(runs.past));
  calibration.onSwap.push(() => jog.centreTarget("New calibration in force"));
  $("rec-form").addEventListener("submit", (e) => { e.preventDefault(); recorder.showRecorder(status.snap); });

  stream.on("state", (s) => {
    status.onState(s);
    // Pills and badges at once, not on the next animation frame: a busy compositor (a
    // software-rendered 3D view on a loaded PC) can hold frames back for seconds, and
    // what the page says must follow the stage, not the frame rate. Only the changed
    // texts are written, so this costs little at 30 Hz.
    status.render();
    guide.render();
    chart.record(s);
    strip.record(s);
    recorder.onState(s);
    jog.onState(s);
  });
  stream.on("event", (ev) => onEvent(ui, ev));
  stream.on("stale", ({ why, lost }) => {
    jog.stopHold();
    status.markStale(true, why, lost !== false);
    showMessage(lost === false ? `The stage process is away (${operatorText(why)}); waiting for it…`
      : "Lost the connection to the console; reconnecting…");
    // After this paint: viser's client, reacting to its own socket's close (which the server
    // sends just after this stream's), can hold the page's thread for seconds.
    if (lost) setTimeout(() => view.suspend(), 20);
  });
  stream.on("live", ({ reconnect }) => {
    status.loadHealth();
    control.load();
    calibration.load();
    log.loadHistory();
    recorder.probe();
    if (reconnect) {
      chart.clear();
      strip.clear();
      runs.list();
      positions.load();
      view.onReconnect();
      recorder.forget();
      showMessage("Connected to the console again", "info");
    }
  });
  stream.start();
  runs.list();
  jog.centreTarget();
  const frame = (now) => {
    chart.draw(now);
    strip.draw(now);
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
}

document.addEventListener("DOMContentLoaded", start);
