"""The web process's view of the stage process: a ``ControlLoop`` look-alike over ``server.ipc``.

Routes, the websocket fan-out and the 3D view call the same methods they would call on an
in-process loop. Snapshots and events arrive on a stream the link keeps subscribed, so a
state read never crosses the process boundary; commands take a connection from a small
pool (concurrent callers never queue behind one another, and a waiting move holds only its
own); a halt goes down its own socket. When the stage process is gone the link says why,
every call raises ``NotConnectedError`` (503), and it reconnects by itself.
"""

from __future__ import annotations

import logging
import math
import queue
import socket
import threading
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from server import ipc
from server.calibrations import Version, kinematics_from_wire
from server.events import EventBus
from server.loop_api import Axis
from server.runs import RunParams
from server.snapshot import ClockName, StateSnapshot
from server.stages import ControllerRecord, NotConnectedError, StageInfo
from sim.controller import LoopMode
from sim.kinematics import StageKinematics
from sim.types import FloatArray, Pose
from sim.workspace import Reachability, StrokeRange

log = logging.getLogger(__name__)

_RETRY_S = 0.1  # between attempts to reach a stage process that is not (yet) there
_CALL_TIMEOUT_S = 5.0
_HALT_TIMEOUT_S = 1.0
_STREAM_STALE_S = 1.0  # a silent stream this long means the stage process hangs


class _StageView:
    """What the routes read as ``loop.stage``: the backend's info, as the stage process said."""

    def __init__(self, info: StageInfo) -> None:
        self.info = info


class StageLink:
    """A remote ``ControlLoop``; see the module docstring."""

    def __init__(self, ipc_dir: Path, bus: EventBus, stream_hz: float = 100.0) -> None:
        self._command_path = ipc_dir / ipc.COMMAND_SOCKET
        self._halt_path = ipc_dir / ipc.HALT_SOCKET
        self._bus = bus
        self._stream_hz = stream_hz
        self._pool: queue.SimpleQueue[socket.socket] = queue.SimpleQueue()
        self._halt_lock = threading.Lock()
        self._halt_sock: socket.socket | None = None
        self._cond = threading.Condition()
        self._snapshot: StateSnapshot | None = None
        self._down: str | None = "waiting for the stage process"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.process: dict[str, Any] = {}
        self.storage: dict[str, Any] = {"ok": True, "error": None, "lost_events": 0}
        self._stage: _StageView | None = None
        self.kinematics = StageKinematics.default()
        self.kinematics_version = 0
        self.rate_hz = 0.0
        self.clock: ClockName = "wall"

    # --- the link's own life --------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="stage-link", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        while not self._pool.empty():
            self._pool.get_nowait().close()

    def wait_ready(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self._down is None, timeout_s)

    @property
    def stage(self) -> _StageView:
        if self._stage is None:
            raise NotConnectedError(self._down or "the stage process has not said hello yet")
        return self._stage

    @property
    def down_reason(self) -> str | None:
        return self._down

    @property
    def running(self) -> bool:
        return self._down is None and self._snapshot is not None and self._snapshot.stats.ticks > 0

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._follow()
            except (OSError, ConnectionError, ValueError, KeyError) as exc:
                reason = f"the stage process is not answering ({type(exc).__name__}: {exc})"
                if self._down is None:
                    log.error("%s", reason)
                    self._bus.publish("stage_lost", "web", reason=reason)
                self._mark_down(reason)
            self._stop.wait(_RETRY_S)

    def _mark_down(self, reason: str) -> None:
        with self._cond:
            self._down = reason
            self._cond.notify_all()
        while not self._pool.empty():
            self._pool.get_nowait().close()

    def _follow(self) -> None:
        """Greet the stage process, then read its stream until it ends."""
        with ipc.connect(self._command_path, _CALL_TIMEOUT_S) as sock:
            ipc.send(sock, {"op": "hello"})
            hello = ipc.receive(sock)["result"]
            self._greet(hello)
            ipc.send(sock, {"op": "subscribe", "hz": self._stream_hz})
            sock.settimeout(_STREAM_STALE_S)
            while not self._stop.is_set():
                message = ipc.receive(sock)
                snap = ipc.snapshot_from_wire(message["snapshot"])
                if snap.kinematics_version != self.kinematics_version:
                    self._refetch_kinematics()  # before the snapshot that announces it
                for e in message["events"]:
                    self._bus.inject(ipc.event_from_wire(e))
                self.storage = message["storage"]
                with self._cond:
                    self._snapshot = snap
                    if self._down is not None:
                        log.info("stage process %s reached", self.process.get("pid"))
                        self._down = None
                    self._cond.notify_all()

    def _greet(self, hello: dict[str, Any]) -> None:
        info = dict(hello["info"])
        info["stroke"] = StrokeRange(**info["stroke"])
        info["probe_channels"] = tuple(info["probe_channels"])
        self._stage = _StageView(StageInfo(**info))
        self._take_kinematics(hello["kinematics"])
        self.process = dict(hello["process"])
        self.rate_hz = float(hello["rate_hz"])
        self.clock = hello["clock"]

    def _take_kinematics(self, wire: dict[str, Any]) -> None:
        self.kinematics = kinematics_from_wire(wire)
        self.kinematics_version = int(wire.get("version", 0))

    def _refetch_kinematics(self) -> None:
        """The stage process swapped its kinematics (a calibration): take the new object."""
        with ipc.connect(self._command_path, _CALL_TIMEOUT_S) as sock:
            ipc.send(sock, {"op": "kinematics", "args": {}})
            reply = ipc.receive(sock)
        if not reply.get("ok"):
            raise ipc.error_from_wire(reply.get("error", {}))
        self._take_kinematics(reply["result"])

    # --- calls ------------------------------------------------------------------------

    def call(self, op: str, reply_within_s: float = _CALL_TIMEOUT_S, **args: Any) -> Any:
        result, blob = self._call(op, reply_within_s, **args)
        if blob is not None:
            return list(result["columns"]), blob
        return result

    def _call(self, op: str, reply_within_s: float, **args: Any) -> tuple[Any, FloatArray | None]:
        """One op's result, and its binary part when it has one."""
        if self._down is not None:
            raise NotConnectedError(self._down)
        try:
            sock = self._pool.get_nowait()
        except queue.Empty:
            try:
                sock = ipc.connect(self._command_path, reply_within_s)
            except OSError as exc:
                raise NotConnectedError(f"the stage process is not answering: {exc}") from exc
        try:
            sock.settimeout(reply_within_s)
            ipc.send(sock, {"op": op, "args": args})
            reply = ipc.receive(sock)
            blob = ipc.receive_blob(sock, reply["result"]) if "blob" in reply else None
        except (OSError, ConnectionError) as exc:
            sock.close()
            raise NotConnectedError(f"the stage process did not answer {op!r}: {exc}") from exc
        self._pool.put(sock)
        if not reply.get("ok"):
            raise ipc.error_from_wire(reply.get("error", {}))
        return reply.get("result"), blob

    def snapshot(self) -> StateSnapshot:
        """The latest streamed state; raises NotConnectedError while the stage process is away."""
        snap = self._snapshot
        if self._down is not None or snap is None:
            raise NotConnectedError(self._down or "no state from the stage process yet")
        return snap

    def check(self, pose: Pose) -> Reachability:
        """Dry run, computed here with the stage's own kinematics: no round trip."""
        if not all(math.isfinite(v) for v in pose):
            raise ValueError("pose must be finite")
        return self.kinematics.check(self.stage.info.stroke, Pose(*pose))

    def request_move(self, pose: Pose, source: str) -> int:
        return int(self.call("move", pose=list(pose), source=source))

    def request_recorded_move(self, pose: Pose, source: str) -> int:
        """A move armed for the controller's own record (``server.loop_api.ControllerRecords``)."""
        return int(self.call("move", pose=list(pose), source=source, controller_record=True))

    def controller_record(self, move_id: int) -> ControllerRecord | None:
        meta, blob = self._call("controller_record", _CALL_TIMEOUT_S, move_id=move_id)
        if meta is None or blob is None:
            return None

        def num(v: float | None) -> float:
            return math.nan if v is None else float(v)

        return ControllerRecord(
            state=meta["state"], rate_hz=num(meta["rate_hz"]), t0_s=num(meta["t0_s"]),
            t0_uncertainty_s=num(meta["t0_uncertainty_s"]), names=tuple(meta["columns"]),
            sources=tuple(meta["sources"]), values=blob, points=int(meta["points"]),
            error=meta["error"],
        )  # fmt: skip

    def request_jog(self, axis: Axis, step: float, source: str) -> tuple[Pose, int]:
        pose, move_id = self.call("jog", axis=axis, step=step, source=source)
        return Pose(*pose), int(move_id)

    def set_mode(self, mode: LoopMode, source: str) -> None:
        self.call("set_mode", mode=mode, source=source)

    def reset(self, source: str) -> None:
        self.call("reset", source=source)

    def halt(self, source: str) -> None:
        """Down the halt socket; a stage process that is gone comes back halted anyway."""
        line = b"H" + source.encode("utf-8", "replace")[:120].replace(b"\n", b" ") + b"\n"
        with self._halt_lock:
            for _attempt in range(2):
                try:
                    if self._halt_sock is None:
                        self._halt_sock = ipc.connect(self._halt_path, _HALT_TIMEOUT_S)
                    self._halt_sock.sendall(line)
                    if self._halt_sock.recv(1) == ipc.HALT_ACK:
                        return
                except OSError:
                    pass
                if self._halt_sock is not None:
                    self._halt_sock.close()
                    self._halt_sock = None
        log.error("halt from %s could not reach the stage process (%s)", source, self._down)

    def note_refusal(self, source: str, reason: str, pose: Pose) -> None:
        self.call("note_refusal", source=source, reason=reason, pose=list(pose))

    @property
    def control_holder(self) -> str | None:
        holder = self.call("control_holder")
        return None if holder is None else str(holder)

    def claim_control(self, source: str, force: bool = False) -> str | None:
        previous = self.call("claim_control", source=source, force=force)
        return None if previous is None else str(previous)

    def release_control(self, source: str) -> bool:
        return bool(self.call("release_control", source=source))

    def controller_parameters(self) -> dict[str, Any]:
        result: dict[str, Any] = self.call("controller_get")
        return result

    def configure_controller(self, changes: dict[str, Any], source: str) -> dict[str, Any]:
        result: dict[str, Any] = self.call("controller_set", changes=changes, source=source)
        return result

    def recorder_window(
        self, since_s: float | None, until_s: float | None, columns: list[str] | None
    ) -> tuple[list[str], FloatArray]:
        names, rows = self.call("recorder_window", since_s=since_s, until_s=until_s,
                                columns=columns)  # fmt: skip
        return names, rows

    def move_trace(self, move_id: int) -> tuple[list[str], FloatArray] | None:
        result = self.call("move_trace", move_id=move_id)
        return None if result is None else (result[0], result[1])

    def apply_calibration(
        self, model_dict: Any, source: str, validation: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        result: dict[str, Any] = self.call("calibration_apply", model=model_dict,
                                           source=source, validation=validation)  # fmt: skip
        return result

    def revert_calibration(self, version: Version, source: str) -> dict[str, Any]:
        result: dict[str, Any] = self.call("calibration_revert", version=version, source=source)
        return result

    def wait_on_target(self, move_id: int, timeout_s: float) -> StateSnapshot:
        wire = self.call("wait_on_target", timeout_s + _CALL_TIMEOUT_S, move_id=move_id,
                          timeout_s=timeout_s)  # fmt: skip
        return ipc.snapshot_from_wire(wire)

    def wait_until(self, predicate: Callable[[StateSnapshot], bool], timeout_s: float) -> bool:
        """Block until a streamed snapshot satisfies ``predicate``; False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._snapshot is not None and predicate(self._snapshot), timeout_s
            )


class RemoteRuns:
    """The stage process's RunManager, as the run routes call it."""

    def __init__(self, link: StageLink) -> None:
        self._link = link

    @property
    def active_id(self) -> int | None:
        try:
            active = self._link.call("run_active")
        except NotConnectedError:
            return None
        return None if active is None else int(active)

    def start(self, params: RunParams, source: str) -> int:
        return int(self._link.call("run_start", params=asdict(params), source=source))

    def cancel(self, run_id: int, source: str) -> bool:
        return bool(self._link.call("run_cancel", run_id=run_id, source=source))

    def stop(self, timeout_s: float = 5.0) -> None:
        """Runs belong to the stage process: a web process that stops leaves them running."""
