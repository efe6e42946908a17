"""The stage process: the control loop and everything that must keep its deadlines.

It serves the web process over ``server.wire`` (commands, the snapshot stream, halts) and
does nothing else: no HTTP, no JSON schemas, no 3D view share its interpreter lock with
the loop. Run as ``python -m server.stage_process`` by ``microstage serve``'s supervisor,
with its settings in the environment (``MICROSTAGE_*``, ``MICROSTAGE_IPC_DIR`` set).
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from server.common.settings import Settings
from server.stage_process.endpoint import StageEndpoint
from server.stage_process.service import StageService
from server.wire.serve import Dispatcher, StageServer

log = logging.getLogger(__name__)


def serve(service: StageService, ipc_dir: Path) -> StageServer:
    """A started service's operations on the two Unix sockets of ``ipc_dir``, listening."""
    server = StageServer(Dispatcher(StageEndpoint(service)), service.console.halt, service, ipc_dir)
    server.start()
    return server


_SERVE_PRIORITY = 5  # real-time, below the loop thread's (server.stage_process.loop: 10)


def _serve_threads_first() -> None:
    """Make this process's threads real-time (SCHED_FIFO, low priority) before they start.

    Threads inherit the policy of the thread that starts them. The loop thread waits for
    the interpreter lock of whichever IPC thread holds it; an IPC thread that ordinary
    processes (the web process, a build) can preempt while holding the lock would make the
    loop wait for them too (priority inversion). They all block on sockets, never spin.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(_SERVE_PRIORITY))
    except (AttributeError, OSError) as exc:
        log.info("stage process threads keep normal priority (%s)", exc)


def main() -> int:
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s stage[%(process)d] %(name)s: %(message)s",
    )
    settings = Settings()
    if settings.ipc_dir is None:
        print("stage process: MICROSTAGE_IPC_DIR is not set", file=sys.stderr)
        return 2
    service = StageService(settings)
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    parent = os.getppid()
    service.start()  # its threads (the loop raises its own priority) before the IPC ones
    # What exists now (numpy, the plant, the controller) lives for the process: keep it out
    # of the collector's generations, so a full collection does not pause the loop.
    gc.collect()
    gc.freeze()
    if settings.realtime and settings.clock == "wall":
        _serve_threads_first()
    server = serve(service, settings.ipc_dir)
    log.info("stage process up: %s stage at %.0f Hz", settings.stage, service.console.rate_hz)
    while not done.wait(1.0):
        if os.getppid() != parent:  # the supervisor died without telling us: do not linger
            log.warning("supervisor gone; stopping")
            break
    server.close()
    service.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
