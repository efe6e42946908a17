"""The device link's supervisor: after the loop loses its link it reconnects, with backoff,
off the tick path (Moonraker's klippy connection: disconnected, retrying, ready).

The loop records the fault and keeps ticking (it commands nothing while disconnected);
this thread retries ``Stage.connect`` and hands the first readings back to the loop, which
comes back connected but halted: a reset re-arms the console.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from server.stage_process.loop import ControlLoop

log = logging.getLogger(__name__)


class Reconnector:
    """One thread at a time that brings the loop's link back; see the module docstring."""

    def __init__(self, loop: ControlLoop, stop: threading.Event) -> None:
        self._loop = loop
        self._stop = stop
        self._thread: threading.Thread | None = None
        self.backoff_s = (0.2, 5.0)  # first and longest wait between attempts

    def start(self) -> None:
        """Begin retrying, unless a retry is under way already."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._thread = threading.Thread(target=self._run, name="stage-reconnect", daemon=True)
        self._thread.start()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        wait_s, longest_s = self.backoff_s
        stage = self._loop.stage
        while not self._stop.wait(wait_s):
            try:
                readings = stage.connect()
            except Exception as exc:
                log.info("stage still unreachable (%s); retrying in %.1f s", exc, wait_s)
                wait_s = min(2 * wait_s, longest_s)
                continue
            self._loop.link_returned(readings)
            return
