// The operator console: live state from /ws, commands through the REST API.
// No build step: ES modules, one per panel, wired together here.

import { $, command, onRefusal, showMessage } from "./js/api.js";
import { Stream } from "./js/stream.js";
import { Status } from "./js/status.js";
import { ErrorChart } from "./js/chart.js";
import { Jog } from "./js/jog.js";
import { Recorder } from "./js/recorder.js";
import { EventLog, describeSource } from "./js/log.js";
import { Runs } from "./js/runs.js";
import { View3D } from "./js/view3d.js";

const halt = () => command("POST", "/api/halt");

function wireHeader(status) {
  $("halt").addEventListener("click", halt);
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") halt(); });
  $("reset").addEventListener("click", () => command("POST", "/api/reset"));
  $("loop-toggle").addEventListener("click", async () => {
    const s = status.snap;
    if (!s || status.stale) { showMessage("No live state: the loop mode is unknown"); return; }
    const mode = s.loop === "closed" ? "open" : "closed";
    const ok = await command("PUT", "/api/loop", { mode });
    if (ok) showMessage(`End-effector loop ${mode}`, "info");
  });
}

function start() {
  const stream = new Stream();
  const status = new Status();
  const chart = new ErrorChart();
  const jog = new Jog(status);
  const recorder = new Recorder();
  const log = new EventLog();
  const runs = new Runs();
  const view = new View3D(jog, halt);
  window.consoleUi = { stream, status, chart, jog, recorder, log, runs, view }; // for tests and the devtools

  wireHeader(status);
  jog.wirePad();
  jog.wireTargets();
  jog.wireSaved();
  runs.wire();
  view.wire();
  onRefusal((err) => log.local(err));
  $("rec-form").addEventListener("submit", (e) => { e.preventDefault(); recorder.showRecorder(status.snap); });

  stream.on("state", (s) => { status.onState(s); chart.record(s); recorder.onState(s); });
  stream.on("event", (ev) => {
    log.add(ev);
    runs.onEvent(ev);
    if (ev.kind === "fault") showMessage(`Fault: ${ev.data.message || JSON.stringify(ev.data)}`);
    if (ev.kind === "refused") showMessage(`Refused (${describeSource(ev.source)}): ${ev.data.reason}`);
    // storage faults and a forced hand-over of control are shown to every page
    if (ev.kind === "storage_fault") showMessage(`Storage failing, nothing is being recorded: ${ev.data.message}`);
    if (ev.kind === "control" && ev.data.forced) showMessage(`${ev.data.holder} took control from ${ev.data.previous}`, "info");
  });
  stream.on("stale", ({ why, lost }) => {
    jog.stopHold();
    status.markStale(true, why);
    showMessage("Lost the connection to the console; reconnecting…");
    // After this paint: viser's client, reacting to its own socket's close (which the server
    // sends just after this stream's), can hold the page's thread for seconds.
    if (lost) setTimeout(() => view.suspend(), 20);
  });
  stream.on("live", ({ reconnect }) => {
    status.loadHealth();
    log.loadHistory();
    recorder.probe();
    if (reconnect) {
      chart.clear();
      runs.list();
      view.onReconnect();
      recorder.forget();
      showMessage("Connected to the console again", "info");
    }
  });
  stream.start();
  runs.list();
  jog.centreTarget();
  const frame = () => { status.render(); chart.draw(); requestAnimationFrame(frame); };
  requestAnimationFrame(frame);
}

document.addEventListener("DOMContentLoaded", start);
