"""What the stage process owns, assembled: the store writer, the event bus, the console (the
loop and its administration) and run sequencing, started and stopped as one.

``microstage serve`` runs this in its own process (``server.stage_process.main``); the
in-process layout (``server.in_process``: tests, ``--single-process``) builds the same
service beside the web app, through the same code. Constructing it does no I/O: ``start``
opens the store, connects the stage and starts the loop.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import uuid
from typing import Any, TypeVar

from server.common.events import Event, EventBus
from server.common.settings import Settings
from server.common.snapshot import StateSnapshot
from server.common.store import Store
from server.common.twin_status import OFF, TwinStatus, TwinSummary
from server.stage_process.backends import Stage
from server.stage_process.console import StageConsole, build_console
from server.stage_process.run_trace import finish_spools
from server.stage_process.runs import RunManager
from server.stage_process.scans import ScanManager
from server.stage_process.twin_watch import TwinWatch, off_status
from sim.twin import TwinConfig

log = logging.getLogger(__name__)

# The loop thread must get the GIL back within a fraction of its 1 ms period; Python's
# default switch interval (5 ms) would let another thread of this process hold it far longer.
_SWITCH_INTERVAL_S = 0.0002


class StageService:
    """The stage side of the console; see the module docstring."""

    def __init__(self, settings: Settings, stage: Stage | None = None) -> None:
        self.settings = settings
        self.pid = os.getpid()
        self.epoch = uuid.uuid4().hex[:12]  # this process's identity on the stream
        self.started_s = time.time()
        self._stage = stage
        self._store: Store | None = None
        self._bus: EventBus | None = None
        self._console: StageConsole | None = None
        self._runs: RunManager | None = None
        self._scans: ScanManager | None = None
        self._twin: TwinWatch | None = None
        self._previous_switch_s = sys.getswitchinterval()
        self._last_info: object = None
        self._info_version = 0

    @property
    def store(self) -> Store:
        return _started(self._store)

    @property
    def bus(self) -> EventBus:
        return _started(self._bus)

    @property
    def console(self) -> StageConsole:
        return _started(self._console)

    @property
    def runs(self) -> RunManager:
        return _started(self._runs)

    @property
    def scans(self) -> ScanManager:
        return _started(self._scans)

    def start(self) -> None:
        """Open the store, connect the stage (a device not there yet is retried by the
        supervisor, 503 meanwhile), start the loop and say so on the event log."""
        self._store = Store(self.settings.data_dir)  # marks runs a crash interrupted
        for run_id in finish_spools(self.settings.data_dir):  # and keeps their traces
            log.warning("run %d was interrupted: its trace is written from its spool", run_id)
        self._bus = EventBus(self._store)
        self._bus.start()
        try:
            self._console = build_console(self.settings, self._bus, self._stage)
            self._console.connect()
        except Exception:
            self._bus.stop()
            self._store.close()
            raise
        self._runs = RunManager(self._console, self._store, self._bus)
        self._scans = ScanManager(self._console, self._store, self._bus)
        self._previous_switch_s = sys.getswitchinterval()
        if self.settings.clock == "wall":
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
        self._console.start()
        if self.settings.twin:  # beside the loop, on its own thread: never in the tick
            halt = self.settings.twin_halt_on_alarm
            self._twin = TwinWatch(self._console.loop, self._bus, halt, _twin_config(self.settings))
            self._twin.start()
        self._bus.publish(
            "server_start", "stage", stage=self.settings.stage, pid=self.pid,
            halted=self.settings.start_halted, loop_hz=self._console.rate_hz,
        )  # fmt: skip
        if self.settings.restarted_after is not None:  # the supervisor replaced a dead one
            self._bus.publish("stage_restarted", "supervisor", pid=self.pid,
                              reason=f"the stage process {self.settings.restarted_after}; "
                              "restarted halted, holding what the device holds")  # fmt: skip

    def stop(self) -> None:
        """The run cancelled, the loop joined (the device keeps its targets), the log flushed."""
        if self._console is None:
            return
        self.runs.stop()
        self.scans.shutdown()
        if self._twin is not None:
            self._twin.stop()
        self.console.stop()
        self.bus.publish("server_stop", "stage", pid=self.pid)
        self.bus.stop()
        self.store.close()
        sys.setswitchinterval(self._previous_switch_s)

    def storage(self) -> dict[str, Any]:
        """Whether the store's writes succeed (``GET /api/health``'s ``storage``)."""
        store = self.store
        error = store.write_error
        return {"ok": error is None, "error": error, "lost_events": store.lost_events}

    @property
    def twin(self) -> TwinWatch | None:
        """The twin beside the stage (None: switched off, ``Settings.twin``)."""
        return self._twin

    def twin_status(self, since_s: float | None = None) -> TwinStatus:
        if self._twin is None:
            s = self.settings
            return off_status(_twin_config(s).calibration_s, s.twin_halt_on_alarm)
        return self._twin.status(since_s)

    def twin_summary(self) -> TwinSummary:
        """What ``/api/health`` says of the twin: streamed, kept by the watch per batch."""
        return OFF if self._twin is None else self._twin.summary

    def process_info(self) -> dict[str, Any]:
        return {
            "pid": self.pid,
            "started_s": self.started_s,
            "uptime_s": time.time() - self.started_s,
            "ticks": self.console.snapshot().tick,
        }

    # --- what the stream sends (``server.wire.serve.StreamSource``) -----------------------

    def snapshot(self) -> StateSnapshot:
        return self.console.snapshot()

    def events_since(self, seq: int) -> list[Event]:
        return self.bus.since(seq)

    def last_seq(self) -> int:
        return self.bus.last_seq

    def info_version(self) -> int:
        """Bumped whenever the stage's info is replaced (a reconnect to another controller,
        what a reset learned again): the web side then reads it anew."""
        info = self.console.stage.info
        if info is not self._last_info:
            self._last_info = info
            self._info_version += 1
        return self._info_version


T = TypeVar("T")


def _twin_config(settings: Settings) -> TwinConfig:
    """The twin's calibration window from the settings, with as many stretches at rest in
    it per second as the default's (60 in 30 s): a shorter window asks proportionally fewer."""
    seconds = settings.twin_calibration_s
    return TwinConfig(calibration_s=seconds, max_calibration_s=max(120.0, 4 * seconds),
                      min_rest_points=max(1, round(2.0 * seconds)))  # fmt: skip


def _started(part: T | None) -> T:
    if part is None:
        raise RuntimeError("the stage service has not been started")
    return part
