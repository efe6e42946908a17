"""The digital twin beside the stage: one ``sim.twin.TwinMonitor`` fed the recorder's rows
in batches, on a thread of its own, never in the tick.

Every ``period_s`` (20 Hz) the watch reads the rows the loop recorded since its last
batch (by tick index, ``Recorder.since_tick``: the targets sent, the gauges and the raw
probe gaps read after them) and hands them to the monitor, which calibrates on the first
``calibration_s`` of normal operation and then tests every row. Each new alarm is an
event on the bus (``twin_alarm``: signal, fault, value, threshold, t_s, estimate, unit)
and, when asked, halts the stage. A calibration applied to the stage (a new kinematics
version) or a reconnect (the device's servo may not be the one learnt) starts the
calibration again, from the rows after it. The monitor is built on this thread: loading
its compiled kernel takes a second or more, which the tick must never wait for.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

from server.common.events import EventBus
from server.common.twin_status import (
    HISTORY_HZ,
    HISTORY_S,
    RECENT_ALARMS,
    TwinActive,
    TwinAlarmInfo,
    TwinHistory,
    TwinLevelInfo,
    TwinResidualNow,
    TwinStatus,
    TwinSummary,
    finite,
)
from server.stage_process.loop import ControlLoop
from server.stage_process.recorder import Recorder
from sim.twin import TwinAlarm, TwinConfig, TwinMonitor
from sim.twin.model import Residuals
from sim.types import FloatArray

log = logging.getLogger(__name__)

PERIOD_S = 0.1  # 10 Hz: an alarm reaches the bus within 0.1 s; fewer, larger batches cost less
COLUMNS = [
    "t_s",
    *(f"target_l{i}_um" for i in (1, 2, 3)),
    *(f"strain_l{i}_um" for i in (1, 2, 3)),
    *(f"probe{i}_um" for i in (1, 2, 3)),
]
_GAP = np.full((1, len(COLUMNS)), np.nan)  # rows lost between batches: the twin restarts
_HISTORY_ROWS = round(HISTORY_HZ * HISTORY_S)


def group_of(signal: str) -> str:
    """The detector's group of a signal: a gauge is its own, every other is the probes'."""
    return signal if signal.startswith("gauge_") else "probes"


def alarm_info(a: TwinAlarm) -> TwinAlarmInfo:
    return TwinAlarmInfo(a.signal, a.kind, finite(a.value), finite(a.threshold),
                         finite(a.t_s), finite(a.estimate), a.unit)  # fmt: skip


class _History:
    """The pose and probe residuals at ``HISTORY_HZ`` over the last ``HISTORY_S``: a ring
    of rows (t_s, x, y, γ, probe 1-3)."""

    def __init__(self) -> None:
        self._ring = np.full((_HISTORY_ROWS, 7), np.nan)
        self._n = 0
        self._bin = -1  # the last 1/HISTORY_HZ bin of loop time kept

    def add(self, t_s: FloatArray, pose: FloatArray, probe_um: FloatArray) -> None:
        """Keep the first row of every new bin of loop time (a decimation, not a mean: a
        plot of the residual must show its noise as it is)."""
        bins = np.floor(t_s * HISTORY_HZ).astype(np.int64)
        keep = np.flatnonzero(np.diff(bins, prepend=self._bin) > 0)
        if keep.size == 0:
            return
        self._bin = int(bins[-1])
        rows = np.column_stack([t_s[keep], pose[keep], probe_um[keep]])[-_HISTORY_ROWS:]
        at = (self._n + np.arange(rows.shape[0])) % _HISTORY_ROWS
        self._ring[at] = rows
        self._n += rows.shape[0]

    def since(self, since_s: float | None) -> TwinHistory:
        n = min(self._n, _HISTORY_ROWS)
        rows = self._ring[(self._n - n + np.arange(n)) % _HISTORY_ROWS]
        if since_s is not None:
            rows = rows[rows[:, 0] > since_s]
        cols = [[finite(v) for v in rows[:, i].tolist()] for i in range(1, 7)]
        return TwinHistory(rows[:, 0].tolist(), *cols)


class TwinWatch:
    """See the module docstring. ``poll`` is one batch (the thread's work; tests on the
    virtual clock call it after stepping the loop)."""

    def __init__(
        self,
        loop: ControlLoop,
        bus: EventBus,
        halt_on_alarm: bool = False,
        config: TwinConfig | None = None,
        period_s: float = PERIOD_S,
    ) -> None:
        self._loop = loop
        self._bus = bus
        self.halt_on_alarm = halt_on_alarm
        self.config = config if config is not None else TwinConfig()
        self._period_s = period_s
        self._monitor: TwinMonitor | None = None
        self._recorder: Recorder | None = None
        self._next_tick = 0
        self._last_t_s = -np.inf  # the newest reading's time seen
        self._learnt = (-1, -1)  # the kinematics version and link the monitor was built on
        self._lock = threading.Lock()  # one batch at a time; status reads wait for it
        self._recent: deque[TwinAlarmInfo] = deque(maxlen=RECENT_ALARMS)
        self._named: dict[tuple[str, str], TwinAlarmInfo] = {}
        self._history = _History()
        self._latest: TwinResidualNow | None = None
        self._rows = 0
        self._cpu_s = 0.0
        self._cpu_rows = 0
        self._error: str | None = None
        self.summary = TwinSummary(enabled=True, state="calibrating")  # read by the stream
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="twin-watch", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                self.poll()
            except Exception as exc:  # a bug in the twin must not pass unseen, nor stop the stage
                log.exception("the twin failed; it watches no more")
                self._error = f"{type(exc).__name__}: {exc}"
                self.summary = TwinSummary(enabled=True, state="off")
                self._bus.publish("twin_error", "twin", message=self._error)
                return

    # --- one batch ------------------------------------------------------------------------

    def poll(self) -> list[TwinAlarm]:
        """Read the rows recorded since the last batch, run the twin on them, announce its
        new alarms (and halt when asked); the alarms."""
        with self._lock:
            monitor = self._current_monitor()
            recorder = self._recorder
            assert recorder is not None
            first, rows = recorder.since_tick(self._next_tick, COLUMNS)
            if rows.shape[0] == 0:
                return []
            lost = first > self._next_tick
            self._next_tick = first + rows.shape[0]
            if lost:  # the reader fell behind the ring: never join rows across the gap
                rows = np.concatenate([_GAP, rows])
            rows = self._fresh(rows)
            watching = monitor.state == "monitoring"
            cpu0 = time.thread_time()
            u = monitor.update(rows[:, 0], rows[:, 1:4], rows[:, 4:7], rows[:, 7:10])
            if watching:  # the cost of watching, not of the calibration's one fit
                self._cpu_s += time.thread_time() - cpu0
                self._cpu_rows += rows.shape[0]
            self._rows += rows.shape[0]
            if u.state == "monitoring":
                self._keep(u.residuals)
            for a in u.alarms:
                info = alarm_info(a)
                self._recent.append(info)
                self._named[(group_of(a.signal), a.kind)] = info
            self.summary = TwinSummary(True, monitor.state, self._active(monitor))
        for a in u.alarms:  # outside the lock: a halt waits for the loop to apply it
            self._bus.publish("twin_alarm", "twin", **_event_data(a))
        if u.alarms and self.halt_on_alarm and not self._loop.snapshot().halted:
            self._loop.halt("twin")
        return u.alarms

    def _fresh(self, rows: FloatArray) -> FloatArray:
        """The rows with those that read nothing new made gaps: a faulted or disconnected
        loop records its last readings again, at the same time (the twin restarts after)."""
        t = rows[:, 0]
        stale = np.diff(t, prepend=self._last_t_s) <= 0.0
        finite_t = t[np.isfinite(t)]
        if finite_t.size:
            self._last_t_s = float(finite_t.max())
        if stale.any():
            rows = rows.copy()
            rows[stale] = np.nan
        return rows

    def _current_monitor(self) -> TwinMonitor:
        """The monitor, built or started over when the stage it learnt is no longer the
        one in force (a calibration applied, a reconnect, a recorder at a new rate)."""
        loop = self._loop
        learnt = (loop.kinematics_version, loop.links)
        recorder = loop.recorder
        if self._monitor is None:
            self._monitor = TwinMonitor(loop.kinematics, self.config)
        elif learnt != self._learnt or recorder is not self._recorder:
            self._monitor.recalibrate(loop.kinematics)
            log.info("the twin calibrates again (kinematics version %d, link %d)", *learnt)
        else:
            return self._monitor
        self._learnt, self._recorder = learnt, recorder
        self._next_tick = recorder.ticks  # what came before was another stage's behaviour
        self._rows = 0
        self._named.clear()
        self._history = _History()
        self._latest = None
        return self._monitor

    def _keep(self, res: Residuals) -> None:
        if len(res) == 0:
            return
        self._history.add(res.t_s, res.pose, res.probe_um)
        g, p, pose = res.gauge_um[-1].tolist(), res.probe_um[-1].tolist(), res.pose[-1].tolist()
        self._latest = TwinResidualNow(
            float(res.t_s[-1]),
            (finite(g[0]), finite(g[1]), finite(g[2])),
            (finite(p[0]), finite(p[1]), finite(p[2])),
            finite(pose[0]), finite(pose[1]), finite(pose[2]),
        )  # fmt: skip

    def _active(self, monitor: TwinMonitor) -> list[TwinActive]:
        """The alarms not yet re-armed, by the signal their rows named (the group while
        they are still naming it)."""
        out = []
        for group, kind in monitor.active():
            named = self._named.get((group, kind))
            out.append(TwinActive(named.signal if named else group, kind))
        return out

    # --- what the ``twin`` operation answers ----------------------------------------------

    def status(self, since_s: float | None = None) -> TwinStatus:
        """The twin now: state, latest residuals, the pose residual's history after
        ``since_s`` (loop time; None: all kept), levels, active and recent alarms."""
        with self._lock:
            monitor = self._monitor
            levels = [TwinLevelInfo(lv.signal, lv.kind, finite(lv.value), finite(lv.threshold))
                      for lv in (monitor.levels() if monitor else [])]  # fmt: skip
            return TwinStatus(
                enabled=True,
                state="off" if self._error else monitor.state if monitor else "calibrating",
                halt_on_alarm=self.halt_on_alarm,
                rows=self._rows,
                calibration_s=self.config.calibration_s,
                residual=self._latest,
                history=self._history.since(since_s),
                levels=levels,
                active=[] if monitor is None else self._active(monitor),
                recent=list(self._recent),
                cost_us_per_row=self.cost_us_per_row(),
                error=self._error,
            )

    def cost_us_per_row(self) -> float | None:
        """The twin's CPU time per recorder row while monitoring, on its own thread (µs)."""
        return 1e6 * self._cpu_s / self._cpu_rows if self._cpu_rows else None


def _event_data(a: TwinAlarm) -> dict[str, float | str | None]:
    """The ``twin_alarm`` event's data: the alarm, its kind named ``fault``."""
    info = alarm_info(a)
    return {"signal": info.signal, "fault": info.fault, "value": info.value,
            "threshold": info.threshold, "t_s": info.t_s, "estimate": info.estimate,
            "unit": info.unit}  # fmt: skip


def off_status(calibration_s: float, halt_on_alarm: bool) -> TwinStatus:
    """The answer of a console whose twin is switched off."""
    return TwinStatus(enabled=False, state="off", halt_on_alarm=halt_on_alarm, rows=0,
                      calibration_s=calibration_s, residual=None, history=TwinHistory(),
                      levels=[], active=[], recent=[], cost_us_per_row=None)  # fmt: skip
