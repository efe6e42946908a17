"""The event bus: moves, loop changes, halts, faults and run progress.

``publish`` is cheap and never blocks, so the control-loop thread may call it: the event
goes into a ring (read by the websocket fan-out with ``since``) and a queue drained by a
writer thread into the store's event log. Run progress is streamed but not logged (the
points themselves are stored with the run).
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from server.common.store import Store

log = logging.getLogger(__name__)

# storage_fault: it says the log cannot be written, so it is streamed only.
UNLOGGED_KINDS = frozenset({"run_progress", "storage_fault"})


@dataclass(frozen=True)
class Event:
    """One thing that happened: ``seq`` orders events, ``wall_s`` is Unix time."""

    seq: int
    wall_s: float
    kind: str
    source: str
    data: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "wall_s": self.wall_s,
            "kind": self.kind,
            "source": self.source,
            "data": dict(self.data),
        }


class EventBus:
    """Fan-out of events to the store (a writer thread) and to readers polling ``since``."""

    def __init__(self, store: Store | None, ring_size: int = 1024) -> None:
        self._store = store
        self._ring: deque[Event] = deque(maxlen=ring_size)
        self._lock = threading.Lock()
        self._seq = itertools.count(1)
        self._pending: queue.SimpleQueue[Event | None] = queue.SimpleQueue()
        self._writer: threading.Thread | None = None

    def start(self) -> None:
        if self._store is not None and self._writer is None:
            self._writer = threading.Thread(target=self._write, name="event-writer", daemon=True)
            self._writer.start()

    def stop(self) -> None:
        """Flush the pending events into the store and join the writer."""
        if self._writer is not None:
            self._pending.put(None)
            self._writer.join(timeout=5.0)
            self._writer = None

    def publish(self, kind: str, source: str, **data: Any) -> Event:
        with self._lock:
            event = Event(next(self._seq), time.time(), kind, source, data)
            self._ring.append(event)
        if kind not in UNLOGGED_KINDS:
            self._pending.put(event)
        return event

    def inject(self, event: Event) -> Event:
        """Take an event published elsewhere (the stage process), numbered on by this bus:
        a restarted stage process counts from 1 again, and its events must still come
        after every one the pages have seen."""
        with self._lock:
            event = replace(event, seq=next(self._seq))
            self._ring.append(event)
        return event

    @property
    def last_seq(self) -> int:
        with self._lock:
            return self._ring[-1].seq if self._ring else 0

    def since(self, seq: int) -> list[Event]:
        """Events after ``seq`` still in the ring, oldest first."""
        with self._lock:
            return [e for e in self._ring if e.seq > seq]

    def _append(self, batch: list[Event]) -> None:
        assert self._store is not None
        failing_before = self._store.write_error is not None
        try:
            self._store.append_events([(e.wall_s, e.kind, e.source, e.data) for e in batch])
        except Exception as exc:
            log.exception("could not log %d event(s)", len(batch))
            if not failing_before:  # tell every page once per outage, not per batch
                self.publish("storage_fault", "store", message=str(exc), lost=len(batch))

    def _write(self) -> None:
        assert self._store is not None
        while True:
            first = self._pending.get()
            batch = [] if first is None else [first]
            done = first is None
            while not done:  # drain what has piled up into one transaction
                try:
                    item = self._pending.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    done = True
                else:
                    batch.append(item)
            if batch:
                self._append(batch)
            if done:
                return
