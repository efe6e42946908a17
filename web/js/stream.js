// The /ws state stream: reconnects on its own, and says when its data went stale.
// The server sends state at 30 Hz, so 0.8 s without a message means it is gone (or the
// network is): then every listener is told, well inside the 1 s the operator is promised.

const STALE_MS = 800;
const WATCH_MS = 100;
const FROZEN_MS = 300; // a 100 ms timer this late means the page itself was not running
const RETRY_MS = [250, 500, 1000, 2000];
const BUSY_MAX_MS = 3000; // silence behind our own long tasks is judged stale after this anyway
// After a bye the stopping console still accepts sockets for about a second (it closes the
// streams before its listener) and would answer with its last states: the page would look
// live again for a moment. The first try waits until that console is gone.
const AFTER_BYE_MS = 1500;

export class Stream {
  constructor() {
    this.listeners = { state: [], event: [], live: [], stale: [] };
    this.live = false;
    this.lastMs = 0;
    this.attempt = 0;
    this.everLive = false;
    this.ws = null;
    // The end of the page's latest long task (a 3D view loading on SwiftShader: many tasks
    // of 0.1-0.9 s). Messages queue behind them, so silence then is not the server's.
    this.busyEndMs = 0;
    if (typeof PerformanceObserver !== "undefined" &&
        (PerformanceObserver.supportedEntryTypes || []).includes("longtask")) {
      new PerformanceObserver((list) => {
        for (const e of list.getEntries()) this.busyEndMs = Math.max(this.busyEndMs, e.startTime + e.duration);
      }).observe({ entryTypes: ["longtask"] });
    }
  }

  on(kind, fn) { this.listeners[kind].push(fn); }

  emit(kind, arg) {
    for (const fn of this.listeners[kind]) {
      try { fn(arg); } catch (err) { console.error(err); } // one panel's bug is not the page's
    }
  }

  start() {
    this.open();
    setInterval(() => this.watch(), WATCH_MS);
  }

  open() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}/ws`);
    this.ws = ws;
    ws.onmessage = (msg) => {
      if (ws !== this.ws) return;
      this.lastMs = performance.now();
      const m = JSON.parse(msg.data);
      if (m.type === "bye") {  // the console is stopping: stale now, before its sockets close
        this.goStale(m.data.reason);
        this.reconnect(AFTER_BYE_MS);
        return;
      }
      if (m.type === "stage_down") {  // the web answers, the stage process does not: stale
        if (this.live) {
          this.live = false;
          this.emit("stale", { why: `the stage process is away: ${m.data.reason}`, lost: false });
        }
        return;
      }
      if (!this.live) {
        this.live = true;
        this.attempt = 0;
        this.emit("live", { reconnect: this.everLive });
        this.everLive = true;
      }
      if (m.type === "state") this.emit("state", m.data);
      else if (m.type === "event") this.emit("event", m.data);
    };
    ws.onclose = () => {
      if (ws !== this.ws) return;
      this.goStale("the connection to the console closed");
      this.reconnect();
    };
  }

  // Drop the current socket (a silent one may take long to report its close) and try again.
  reconnect(atLeastMs = 0) {
    const old = this.ws;
    this.ws = null;
    if (old) { old.onclose = null; old.onmessage = null; old.close(); }
    const wait = Math.max(atLeastMs, RETRY_MS[Math.min(this.attempt++, RETRY_MS.length - 1)]);
    setTimeout(() => this.open(), wait);
  }

  // A page whose main thread was frozen (a software-rendered 3D frame can hold it for
  // seconds on a loaded PC) may have messages queued behind this late timer: the frozen
  // time is not the server's silence, so judge on the next tick, after those messages.
  watch() {
    const now = performance.now();
    const prev = this.lastTick || now;
    this.lastTick = now;
    if (now - prev > FROZEN_MS) return;
    // A long task of ours ended since the last tick: messages queued behind it may not have
    // run yet, so judge on the next tick (one tick late at most, 3 s of silence at most).
    if (this.busyEndMs > prev && now - this.lastMs < BUSY_MAX_MS) return;
    if (this.live && now - this.lastMs > STALE_MS) {
      this.goStale("no data from the console for 0.8 s");
      this.reconnect();
    }
  }

  // The connection itself is lost (closed, or silent): ``lost`` tells the page so, unlike a
  // stage process that is away behind a web process still answering.
  goStale(why) {
    if (!this.live) return;
    this.live = false;
    this.emit("stale", { why, sinceMs: this.lastMs, lost: true });
  }
}
