"""The controller's records of moves as the backend keeps them: asked for from any thread,
taken by the loop thread one at a time, the last few kept for their traces.

``RecordDesk`` holds the plan learnt at connect (tables, trigger, ``RTR``); requests wait
in a thread-safe queue that the loop thread's ``exchange`` reads (``current``).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from dataclasses import dataclass

from server.common.errors import FaultError
from server.common.stage_info import ControllerRecord
from server.gcs import firmware, recording
from server.gcs.learn import Facts

log = logging.getLogger(__name__)

RECORDS_KEPT = 8  # finished controller records kept for their trace
CHUNK_BUDGET = 0.75  # of the loop's period: the most a tick carrying a record chunk may take


@dataclass(frozen=True)
class RecordPlan:
    """How this controller's records are taken: tables, trigger, points per servo cycle."""

    tables: tuple[recording.Table, ...]
    trigger: int
    rate_cycles: int
    servo_rate_hz: float
    why: str  # why this trigger (or why no record at all)

    @property
    def rate_hz(self) -> float:
        return self.servo_rate_hz / self.rate_cycles if self.tables else 0.0


NO_PLAN = RecordPlan((), 0, 1, 0.0, "not connected yet")


def plan_records(facts: Facts, axes: tuple[str, ...], settings: recording.Settings) -> RecordPlan:
    """How this controller records a move: tables of the options ``HDR?`` lists, a
    trigger that starts once (``firmware.choose_trigger``), ``RTR`` from ``TNR?`` and the
    servo cycle; no tables (and why) when its recorder cannot be used."""
    rate_hz = 1.0 / facts.servo_cycle_s
    trigger, why = firmware.choose_trigger(facts.recorder)
    options = firmware.recordable_options(facts.recorder)
    tables = recording.plan_tables(axes, facts.record_tables, options)
    if not facts.record_tables:
        why = "TNR?/DRL? unanswered at connect"
    elif trigger is None or firmware.OPTION_GAUGE not in options:
        why, tables = f"{why}; record options {sorted(options)}", ()
    if not tables:
        log.info("no usable data recorder (%s): moves get no controller record", why)
        return RecordPlan((), 0, 1, rate_hz, why)
    cycles = settings.rate_cycles or firmware.record_rate_cycles(
        rate_hz, facts.record_tables, settings.longest_s
    )
    return RecordPlan(tables, trigger or firmware.TRIGGER_AT_ONCE, cycles, rate_hz, why)


class RecordDesk:
    """Requests, the record being taken and the records kept; see the module docstring."""

    def __init__(self, settings: recording.Settings) -> None:
        self.settings = settings
        self.plan = NO_PLAN
        self._requests: queue.SimpleQueue[recording.Recording] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._records: dict[int, recording.Recording] = {}  # by ticket, oldest first
        self._taking: recording.Recording | None = None  # the loop thread's

    def arm(self, loop_rate_hz: float) -> int:
        """A ticket for the next move's record; FaultError without a recorder, or busy."""
        plan = self.plan
        if not plan.tables:
            raise FaultError(
                f"this controller offers no data recorder the console can read ({plan.why})"
            )
        budget_s = CHUNK_BUDGET / loop_rate_hz if loop_rate_hz > 0 else math.inf
        rec = recording.Recording(
            plan.tables, plan.servo_rate_hz, self.settings, budget_s, plan.trigger, plan.rate_cycles
        )
        with self._lock:
            busy = next((r for r in self._records.values() if r.busy), None)
            if busy is not None:
                raise FaultError(
                    f"the controller's recorder is busy with move {busy.move_id}'s record "
                    f"({busy.state}, {busy.read} of {busy.points or '?'} points read): "
                    "ask again once it is complete"
                )
            self._records[rec.ticket] = rec
            for old in list(self._records)[:-RECORDS_KEPT]:
                del self._records[old]
        self._requests.put(rec)
        return rec.ticket

    def bind(
        self, ticket: int, move_id: int, targets_um: tuple[float, float, float] | None
    ) -> None:
        with self._lock:
            rec = self._records[ticket]
            rec.targets_um = targets_um
            rec.move_id = move_id  # last: the loop thread reads it without the lock

    def cancel(self, ticket: int) -> None:
        with self._lock:
            rec = self._records.pop(ticket, None)
        if rec is not None:
            rec.cancel()

    def view(self, move_id: int) -> ControllerRecord | None:
        with self._lock:
            rec = next((r for r in self._records.values() if r.move_id == move_id), None)
        if rec is None:
            return None
        state, rate_hz, t0_s, t0_unc_s, sources, values, points, error = rec.view()
        return ControllerRecord(
            state=state,  # type: ignore[arg-type]
            rate_hz=rate_hz,
            t0_s=t0_s,
            t0_uncertainty_s=t0_unc_s,
            names=tuple(t.name for t in rec.tables),
            sources=sources,
            values=values,
            points=points,
            error=error,
        )

    def current(self) -> recording.Recording | None:
        """The loop thread's record being taken, or the next one asked for."""
        rec = self._taking
        while rec is None or not rec.busy:
            try:
                rec = self._requests.get_nowait()
            except queue.Empty:
                rec = None
                break
        self._taking = rec
        return rec

    def fail_all(self, why: str) -> None:
        with self._lock:
            for rec in self._records.values():
                rec.fail(why)
