"""The stage process: the control loop and everything that must keep its deadlines.

It serves the web process over ``server.ipc`` (commands, the snapshot stream, halts) and
does nothing else: no HTTP, no JSON schemas, no 3D view share its interpreter lock with
the loop. Run as ``python -m server.stage_process`` by ``microstage serve``'s supervisor,
with its settings in the environment (``MICROSTAGE_*``, ``MICROSTAGE_IPC_DIR`` set).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from server import ipc
from server.loop_api import controller_records
from server.runs import RunParams
from server.settings import Settings
from server.stage_service import StageService
from server.stages import ControllerRecord, StageError
from sim.types import FloatArray, Pose

log = logging.getLogger(__name__)

_MAX_STREAM_HZ = 500.0
Handler = Callable[[dict[str, Any]], Any]


class StageServer:
    """Serves one StageService on the two Unix sockets of ``ipc_dir``."""

    def __init__(self, service: StageService, ipc_dir: Path) -> None:
        self.service = service
        self.ipc_dir = ipc_dir
        self._stop = threading.Event()
        self._sockets: list[socket.socket] = []
        loop, runs = service.loop, service.runs
        self._handlers: dict[str, Handler] = {
            "hello": lambda a: self.hello(),
            "process": lambda a: service.process_info(),
            "snapshot": lambda a: ipc.snapshot_to_wire(loop.snapshot()),
            "move": self._move,
            "controller_record": lambda a: _record_blob(
                controller_records(loop).controller_record(int(a["move_id"]))
            ),
            "jog": lambda a: loop.request_jog(a["axis"], float(a["step"]), a["source"]),
            "set_mode": lambda a: loop.set_mode(a["mode"], a["source"]),
            "reset": lambda a: loop.reset(a["source"]),
            "halt": lambda a: loop.halt(a["source"]),
            "wait_on_target": lambda a: ipc.snapshot_to_wire(
                loop.wait_on_target(int(a["move_id"]), float(a["timeout_s"]))
            ),
            "run_start": lambda a: runs.start(RunParams(**a["params"]), a["source"]),
            "run_cancel": lambda a: runs.cancel(int(a["run_id"]), a["source"]),
            "run_active": lambda a: runs.active_id,
            "controller_get": lambda a: loop.controller_parameters(),
            "control_holder": lambda a: loop.control_holder,
            "note_refusal": lambda a: loop.note_refusal(
                str(a["source"]), str(a["reason"]), Pose(*a["pose"])
            ),
            "claim_control": lambda a: loop.claim_control(a["source"], bool(a["force"])),
            "release_control": lambda a: loop.release_control(a["source"]),
            "recorder_window": lambda a: _blob(
                loop.recorder_window(a.get("since_s"), a.get("until_s"), a.get("columns"))
            ),
            "move_trace": lambda a: _blob(loop.move_trace(int(a["move_id"]))),
            "controller_set": lambda a: loop.configure_controller(a["changes"], a["source"]),
            "calibration_apply": lambda a: loop.apply_calibration(
                a["model"], a["source"], a.get("validation")
            ),
            "calibration_revert": lambda a: loop.revert_calibration(a["version"], a["source"]),
            "kinematics": lambda a: loop.kinematics_model(),
        }

    def _move(self, a: dict[str, Any]) -> int:
        """A move; with ``controller_record``, armed for the controller's record first."""
        loop, pose = self.service.loop, Pose(*a["pose"])
        if a.get("controller_record"):
            return controller_records(loop).request_recorded_move(pose, a["source"])
        return loop.request_move(pose, a["source"])

    def hello(self) -> dict[str, Any]:
        """What the web process needs once: who this is, the stage, the kinematics."""
        loop, info = self.service.loop, self.service.loop.stage.info
        return {
            "process": self.service.process_info(),
            "info": {**asdict(info), "stroke": asdict(info.stroke)},
            "kinematics": loop.kinematics_model(),
            "rate_hz": loop.rate_hz,
            "clock": loop.clock,
        }

    # --- sockets ------------------------------------------------------------------------

    def _listen(self, name: str) -> socket.socket:
        path = self.ipc_dir / name
        path.unlink(missing_ok=True)  # a stale socket of a killed predecessor
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.bind(str(path))
        os.chmod(path, 0o600)
        sock.listen(64)
        self._sockets.append(sock)
        return sock

    def start(self) -> None:
        self.ipc_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        halt_sock = self._listen(ipc.HALT_SOCKET)
        command_sock = self._listen(ipc.COMMAND_SOCKET)
        threading.Thread(
            target=self._serve_halts, args=(halt_sock,), name="halt", daemon=True
        ).start()
        threading.Thread(
            target=self._accept, args=(command_sock,), name="ipc-accept", daemon=True
        ).start()

    def close(self) -> None:
        self._stop.set()
        for sock in self._sockets:
            sock.close()

    def _serve_halts(self, listener: socket.socket) -> None:
        """One halt per byte, answered at once: this thread does nothing else."""
        while not self._stop.is_set():
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            threading.Thread(target=self._halt_conn, args=(conn,), daemon=True).start()

    def _halt_conn(self, conn: socket.socket) -> None:
        """Lines of ``H<source>``: each halts the loop, then is acknowledged with one byte."""
        with conn, conn.makefile("rb") as lines, contextlib.suppress(OSError):
            for line in lines:
                if not line.startswith(ipc.HALT_BYTE):
                    return
                source = line[1:].strip().decode("utf-8", "replace") or "web"
                try:
                    self.service.loop.halt(source)
                finally:
                    conn.sendall(ipc.HALT_ACK)

    def _accept(self, listener: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), name="ipc-conn", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            try:
                while True:
                    request = ipc.receive(conn)
                    if request.get("op") == "subscribe":
                        self._stream(conn, float(request.get("hz", 100.0)))
                        return
                    reply = self._reply(request)
                    if isinstance(reply, ipc.Blob):
                        ipc.send_blob(conn, reply)
                    else:
                        ipc.send(conn, reply)
            except (ConnectionError, OSError):
                return  # the web process went away; the loop goes on

    def _reply(self, request: dict[str, Any]) -> dict[str, Any] | ipc.Blob:
        handler = self._handlers.get(str(request.get("op")))
        if handler is None:
            return {"ok": False, "error": {"type": "ValueError", "message": "unknown op"}}
        try:
            result = handler(request.get("args", {}))
            if isinstance(result, ipc.Blob):
                return result
            return {"ok": True, "result": _plain(result)}
        except (ValueError, TypeError, KeyError) as exc:
            return {"ok": False, "error": ipc.error_to_wire(ValueError(str(exc)))}
        except Exception as exc:
            if not isinstance(exc, StageError):
                log.exception("command %r failed", request.get("op"))
            return {"ok": False, "error": ipc.error_to_wire(exc)}

    def _stream(self, conn: socket.socket, hz: float) -> None:
        """Snapshots at ``hz`` and every new event, until the subscriber leaves."""
        period = 1.0 / min(max(hz, 1.0), _MAX_STREAM_HZ)
        loop, bus = self.service.loop, self.service.bus
        seq = bus.last_seq
        last_tick = -1
        while not self._stop.wait(period):
            events = bus.since(seq)
            if events:
                seq = events[-1].seq
            snap = loop.snapshot()
            if snap.tick == last_tick and not events:
                continue  # a halted virtual clock, or nothing new: send nothing
            last_tick = snap.tick
            ipc.send(
                conn,
                {
                    "type": "state",
                    "snapshot": ipc.snapshot_to_wire(snap),
                    "events": [e.as_dict() for e in events],
                    "storage": self.service.storage_status(),
                },
            )


def _blob(named: tuple[list[str], FloatArray] | None) -> ipc.Blob | None:
    """Recorder rows as a binary reply (None: no such move in the ring)."""
    if named is None:
        return None
    names, rows = named
    return ipc.Blob({"columns": names}, rows)


def _record_blob(rec: ControllerRecord | None) -> ipc.Blob | None:
    """A controller record as a binary reply: its rows, and the rest as JSON (NaN: null)."""
    if rec is None:
        return None

    def finite(v: float) -> float | None:
        return v if v == v and abs(v) != float("inf") else None

    meta = {
        "columns": list(rec.names), "state": rec.state, "rate_hz": finite(rec.rate_hz),
        "t0_s": finite(rec.t0_s), "t0_uncertainty_s": finite(rec.t0_uncertainty_s),
        "sources": list(rec.sources), "points": rec.points, "error": rec.error,
    }  # fmt: skip
    return ipc.Blob(meta, rec.values)


def _plain(value: Any) -> Any:
    """Results as JSON: named tuples become lists, everything else is already plain."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


_SERVE_PRIORITY = 5  # real-time, below the loop thread's (server.loop: 10)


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
    server = StageServer(service, settings.ipc_dir)
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    parent = os.getppid()
    # What exists now (numpy, numba, the plant, the controller) lives for the process: keep
    # it out of the collector's generations, so a full collection does not pause the loop.
    gc.collect()
    gc.freeze()
    if settings.realtime and settings.clock == "wall":
        _serve_threads_first()
    server.start()
    service.start()
    log.info("stage process up: %s stage at %.0f Hz", settings.stage, service.loop.rate_hz)
    while not done.wait(1.0):
        if os.getppid() != parent:  # the supervisor died without telling us: do not linger
            log.warning("supervisor gone; stopping")
            break
    server.close()
    service.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
