"""What crosses the wire as JSON: snapshots, events and refusals, both ways.

A snapshot goes out flat and comes back as the same ``StateSnapshot``; an event keeps its
fields; a refusal goes out as its class name and comes back as the same class, so the web
side's one HTTP mapping serves both layouts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Generic, Protocol, TypeVar

from pydantic import TypeAdapter

from server.common.errors import (
    CalibrationError,
    ControlError,
    DeviceError,
    FaultError,
    LimitError,
    NotConnectedError,
    SettleTimeoutError,
    StageError,
)
from server.common.events import Event
from server.common.snapshot import LoopStats, StateSnapshot
from server.common.stage_info import ControllerRecord
from server.common.store import StorageError
from server.common.twin_status import OFF, TwinSummary
from server.wire.framing import ProtocolError
from sim.types import FloatArray, Pose
from sim.workspace import Violation

_SNAPSHOT_FIELDS = tuple(f.name for f in fields(StateSnapshot))
_STATS_FIELDS = tuple(f.name for f in fields(LoopStats))


def snapshot_to_wire(s: StateSnapshot) -> dict[str, Any]:
    """A flat dict (named tuples go out as JSON arrays): ``asdict`` copies deeply and costs
    ~0.4 ms a snapshot, held inside the stage process 100 times a second."""
    out = {name: getattr(s, name) for name in _SNAPSHOT_FIELDS}
    out["stats"] = {name: getattr(s.stats, name) for name in _STATS_FIELDS}
    return out


def _triple(v: Any) -> tuple[float, float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]), float(v[2]))


def _pose(v: Any) -> Pose | None:
    return None if v is None else Pose(float(v[0]), float(v[1]), float(v[2]))


def _flags(v: Any) -> tuple[bool, bool, bool]:
    return (bool(v[0]), bool(v[1]), bool(v[2]))


def snapshot_from_wire(d: dict[str, Any]) -> StateSnapshot:
    setpoint = _pose(d["setpoint"])
    target, strain, voltage = (
        _triple(d["target_um"]),
        _triple(d["strain_um"]),
        _triple(d["voltage_v"]),
    )
    if setpoint is None or target is None or strain is None or voltage is None:
        raise ProtocolError("a snapshot lacks its setpoint, targets, gauges or voltages")
    return StateSnapshot(
        **{
            **d,
            "setpoint": setpoint,
            "measured": _pose(d["measured"]),
            "probe_um": _triple(d["probe_um"]),
            "true": _pose(d["true"]),
            "target_um": target,
            "strain_um": strain,
            "voltage_v": voltage,
            "true_l_um": _triple(d["true_l_um"]),
            "on_target_axes": _flags(d["on_target_axes"]),
            "saturated": _flags(d["saturated"]),
            "servo_on": _flags(d["servo_on"]),
            "stats": LoopStats(**d["stats"]),
        }
    )


_TWIN_SUMMARY: TypeAdapter[TwinSummary] = TypeAdapter(TwinSummary)


def twin_summary_to_wire(summary: TwinSummary) -> Any:
    return _TWIN_SUMMARY.dump_python(summary, mode="json")


def twin_summary_from_wire(data: Any) -> TwinSummary:
    """The twin's summary (a stage process that sends none runs no twin)."""
    return OFF if data is None else _TWIN_SUMMARY.validate_python(data)


def event_from_wire(d: dict[str, Any]) -> Event:
    return Event(int(d["seq"]), float(d["wall_s"]), str(d["kind"]), str(d["source"]), d["data"])


_ERRORS: dict[str, type[Exception]] = {
    cls.__name__: cls
    for cls in (
        StageError, LimitError, FaultError, NotConnectedError, SettleTimeoutError, ControlError,
        CalibrationError, StorageError, ValueError, KeyError,
    )
}  # fmt: skip


def error_to_wire(exc: Exception) -> dict[str, Any]:
    """A refusal as data, named by the nearest class the other side knows (a subclass of
    ValueError is a ValueError there); anything else is a bug, sent as such."""
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    known = ("DeviceError", *_ERRORS)
    kind = next((c.__name__ for c in type(exc).__mro__ if c.__name__ in known), type(exc).__name__)
    out: dict[str, Any] = {"type": kind, "message": text}
    if isinstance(exc, LimitError):
        out["violations"] = [asdict(v) for v in exc.violations]
    if isinstance(exc, DeviceError):
        out.update(code=exc.code, text=exc.text, command=exc.command)
    return out


def error_from_wire(d: dict[str, Any]) -> Exception:
    kind, message = d.get("type", ""), str(d.get("message", ""))
    if kind == "LimitError":
        return LimitError(message, tuple(Violation(**v) for v in d.get("violations", ())))
    if kind == "DeviceError":
        return DeviceError(int(d["code"]), str(d["text"]), str(d.get("command", "")))
    if kind in _ERRORS:
        return _ERRORS[kind](message)
    return RuntimeError(f"the stage process failed: {kind}: {message}")


# --- codecs of the operations' results (``server.wire.ops``) ------------------------------

T = TypeVar("T")
Columns = tuple[list[str], FloatArray]  # named columns of recorder rows (float64, C order)


class Codec(Protocol[T]):
    """How a value crosses: as JSON, with an optional binary part (float64 rows)."""

    def encode(self, value: T) -> tuple[Any, FloatArray | None]: ...

    def decode(self, data: Any, blob: FloatArray | None) -> T: ...


class Plain(Generic[T]):
    """A typed value as pydantic dumps and validates it (dataclasses, named tuples, unions)."""

    def __init__(self, kind: Any) -> None:
        self._adapter: TypeAdapter[T] = TypeAdapter(kind)
        self.kind = kind

    def encode(self, value: T) -> tuple[Any, FloatArray | None]:
        return self._adapter.dump_python(value, mode="json"), None

    def decode(self, data: Any, blob: FloatArray | None) -> T:
        return self._adapter.validate_python(data)


class Json:
    """A JSON document as it is (NaN kept: both ends are Python's json)."""

    def encode(self, value: dict[str, Any]) -> tuple[Any, FloatArray | None]:
        return value, None

    def decode(self, data: Any, blob: FloatArray | None) -> dict[str, Any]:
        if not isinstance(data, dict):
            raise ProtocolError("expected a JSON object")
        return data


class SnapshotCodec:
    def encode(self, value: StateSnapshot) -> tuple[Any, FloatArray | None]:
        return snapshot_to_wire(value), None

    def decode(self, data: Any, blob: FloatArray | None) -> StateSnapshot:
        return snapshot_from_wire(data)


class ColumnsCodec:
    """Recorder rows: the names as JSON, the rows as the binary part (megabytes of them)."""

    def __init__(self, optional: bool = False) -> None:
        self.optional = optional

    def encode(self, value: Columns | None) -> tuple[Any, FloatArray | None]:
        if value is None:
            return None, None
        names, rows = value
        return {"columns": list(names)}, rows

    def decode(self, data: Any, blob: FloatArray | None) -> Columns | None:
        if data is None:
            if not self.optional:
                raise ProtocolError("expected recorder rows")
            return None
        if blob is None:
            raise ProtocolError("recorder rows without their binary part")
        return list(data["columns"]), blob


class RecordCodec:
    """The controller's own record of a move: its rows binary, the rest JSON (NaN: null)."""

    def encode(self, value: ControllerRecord | None) -> tuple[Any, FloatArray | None]:
        if value is None:
            return None, None

        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        meta = {
            "columns": list(value.names), "state": value.state,
            "rate_hz": finite(value.rate_hz), "t0_s": finite(value.t0_s),
            "t0_uncertainty_s": finite(value.t0_uncertainty_s),
            "sources": list(value.sources), "points": value.points, "error": value.error,
        }  # fmt: skip
        return meta, value.values

    def decode(self, data: Any, blob: FloatArray | None) -> ControllerRecord | None:
        if data is None:
            return None
        if blob is None:
            raise ProtocolError("a controller record without its rows")

        def num(v: float | None) -> float:
            return math.nan if v is None else float(v)

        return ControllerRecord(
            state=data["state"], rate_hz=num(data["rate_hz"]), t0_s=num(data["t0_s"]),
            t0_uncertainty_s=num(data["t0_uncertainty_s"]), names=tuple(data["columns"]),
            sources=tuple(data["sources"]), values=blob, points=int(data["points"]),
            error=data["error"],
        )  # fmt: skip


@dataclass(frozen=True)
class Window:
    """Recorder rows, every ``every``-th tick of a window (named, unit-suffixed columns)."""

    names: list[str]
    rows: FloatArray
    every: int


class WindowCodec:
    """A window: the names and the decimation as JSON, the rows as the binary part."""

    def encode(self, value: Window) -> tuple[Any, FloatArray | None]:
        return {"columns": list(value.names), "every": value.every}, value.rows

    def decode(self, data: Any, blob: FloatArray | None) -> Window:
        if blob is None or not isinstance(data, dict):
            raise ProtocolError("recorder rows without their binary part")
        return Window(list(data["columns"]), blob, int(data["every"]))
