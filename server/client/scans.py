"""Scans as the client sees them: the request's fields, the verification, a scan and its
lines; and each scan call once, as data (``Call``), for ``Client`` and ``AsyncClient``.

A refused path (409 with the verification's violations) raises ``ScanRefusedError``, a
``RefusedError`` whose ``scan_violations`` name each limit, the PZT or axis and where,
and whose ``time_scale`` says how many times slower the path would fit (None when no
time scale fixes it: the workspace).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import httpx

from server.client import errors
from server.client._calls import Call, _finite, _json, finish
from server.client._json import Json, obj, opt, req
from server.client.models import Ack, LoopMode

SCAN_STATUSES = ("running", "completed", "cancelled", "failed", "interrupted")
Pattern = Literal["raster", "snake", "spiral", "lissajous", "points"]


@dataclass(frozen=True)
class ScanRequest:
    """A scan as ``POST /api/scans`` takes it (the server validates each field and names
    the one it refuses); exactly one of ``line_rate_hz`` and ``pixel_time_s``. ``points``
    are (x_um, y_um[, gamma_urad[, dwell_s]]) in the scan frame; ``points_text`` a CSV or
    JSON table."""

    pattern: Pattern = "raster"
    center_um: tuple[float, float] = (0.52, 0.88)
    gamma_urad: float = -382.4
    size_um: tuple[float, float] = (10.0, 10.0)
    lines: int = 100
    points_per_line: int = 100
    line_rate_hz: float | None = None
    pixel_time_s: float | None = None
    loop: LoopMode = "closed"
    feedforward: bool = True
    rotation_deg: float = 0.0
    gamma_span_urad: float = 0.0
    forward_data: bool = True
    backward_data: bool | None = None
    data_fraction: float = 0.8
    settle_s: float = 0.3
    points: tuple[tuple[float, ...], ...] | None = None
    points_text: str | None = None

    def to_json(self, verify_only: bool) -> dict[str, Any]:
        """The body; numbers checked finite here (JSON cannot carry NaN)."""
        _finite(gamma_urad=self.gamma_urad, rotation_deg=self.rotation_deg,
                data_fraction=self.data_fraction, settle_s=self.settle_s,
                **{f"center_um[{i}]": v for i, v in enumerate(self.center_um)},
                **{f"size_um[{i}]": v for i, v in enumerate(self.size_um)})  # fmt: skip
        body = {k: v for k, v in asdict(self).items() if v is not None and k != "points"}
        body["center_um"], body["size_um"] = list(self.center_um), list(self.size_um)
        if self.points is not None:
            keys = ("x_um", "y_um", "gamma_urad", "dwell_s")
            body["points"] = [dict(zip(keys, p, strict=False)) for p in self.points]
        return {**body, "verify_only": verify_only}


@dataclass(frozen=True)
class ScanViolation:
    """A limit the path breaks: which (workspace, voltage, pzt_velocity, …), by what
    element (PZT1, x, …), the value and the limit in ``unit``, where, the time scale."""

    limit: str
    element: str
    value: float
    limit_value: float
    unit: str
    message: str
    time_scale: float | None
    where: Mapping[str, Any] | None

    @classmethod
    def from_json(cls, value: object, what: str = "violation") -> ScanViolation:
        d = obj(value, what)
        return cls(
            req(d, "limit", str, what), req(d, "element", str, what),
            req(d, "value", float, what), req(d, "limit_value", float, what),
            req(d, "unit", str, what), req(d, "message", str, what),
            opt(d, "time_scale", float, what), opt(d, "where", dict, what),
        )  # fmt: skip


def _violations(doc: Json, what: str) -> tuple[ScanViolation, ...]:
    items = req(doc, "violations", list, what)
    return tuple(ScanViolation.from_json(v, f"{what}.violations") for v in items)


@dataclass(frozen=True)
class ScanVerification:
    """``POST /api/scans`` with ``verify_only``: ok, the violations, the time scale that
    fits, the worst element, how the stage follows the path (``plan``), all of it in ``raw``."""

    ok: bool
    violations: tuple[ScanViolation, ...]
    time_scale: float | None
    worst: Mapping[str, Any]
    plan: Mapping[str, Any]
    rate_hz: float
    duration_s: float
    raw: Mapping[str, Any]

    @classmethod
    def from_json(cls, value: object, what: str = "verification") -> ScanVerification:
        d = obj(value, what)
        return cls(
            req(d, "ok", bool, what), _violations(d, what), opt(d, "time_scale", float, what),
            req(d, "worst", dict, what), req(d, "plan", dict, what),
            req(d, "rate_hz", float, what), req(d, "duration_s", float, what), d,
        )  # fmt: skip


class ScanRefusedError(errors.RefusedError):
    """409 for a path that breaks a limit: ``verification``, ``scan_violations``,
    ``time_scale`` (None: no time scale fits it)."""

    def __init__(self, message: str, verification: ScanVerification) -> None:
        super().__init__(message, error="ScanRefused")
        self.verification = verification
        self.scan_violations = verification.violations
        self.time_scale = verification.time_scale


@dataclass(frozen=True)
class ScanLine:
    """One line and direction: RMS and peak in-plane tracking error (µm) against the
    truth (None where the stage cannot know it), the probes and the device's gauges."""

    line: int
    direction: str | None
    samples: int
    rms_true_um: float | None
    peak_true_um: float | None
    rms_measured_um: float
    peak_measured_um: float
    rms_gauge_um: float | None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, value: object, what: str = "line") -> ScanLine:
        d = obj(value, what)
        return cls(
            req(d, "line", int, what), opt(d, "direction", str, what), req(d, "samples", int, what),
            opt(d, "rms_true_um", float, what), opt(d, "peak_true_um", float, what),
            req(d, "rms_measured_um", float, what), req(d, "peak_measured_um", float, what),
            opt(d, "rms_gauge_um", float, what), d,
        )  # fmt: skip


@dataclass(frozen=True)
class Scan:
    """A scan as ``GET /api/scans/{id}`` gives it; ``status`` one of ``SCAN_STATUSES``."""

    id: int
    status: str
    message: str | None
    progress: Mapping[str, Any]
    summary: Mapping[str, Any] | None
    lines: tuple[ScanLine, ...]
    params: Mapping[str, Any]
    stage: str
    method: str | None

    @property
    def running(self) -> bool:
        return self.status == "running"

    @property
    def rms_measured_um(self) -> float | None:
        """The in-plane RMS tracking error over every data sample, as the probes saw it."""
        return None if self.summary is None else self.summary.get("rms_measured_um")

    @classmethod
    def from_json(cls, value: object, what: str = "scan") -> Scan:
        d = obj(value, what)
        status = req(d, "status", str, what)
        if status not in SCAN_STATUSES:
            raise errors.ProtocolError(f"{what}.status: unknown scan status {status!r}")
        lines = d.get("lines") or []
        return cls(
            req(d, "id", int, what), status, opt(d, "message", str, what),
            req(d, "progress", dict, what), opt(d, "summary", dict, what),
            tuple(ScanLine.from_json(x, f"{what}.lines") for x in lines),
            req(d, "params", dict, what), req(d, "stage", str, what), opt(d, "method", str, what),
        )  # fmt: skip


def _scan_error(call: Call[Any], response: httpx.Response) -> errors.ClientError | None:
    """A refused path's 409 as ``ScanRefusedError``; None for any other answer."""
    if response.status_code != 409:
        return None
    try:
        body = response.json()
        verification = ScanVerification.from_json(body["verification"])
    except (ValueError, KeyError, TypeError, errors.ProtocolError):
        return None
    return ScanRefusedError(f"{call.method} {call.path}: 409 {body.get('detail')}", verification)


def finish_scan(call: Call[Any], response: httpx.Response) -> Any:
    """``finish``, with a refused path raised as ``ScanRefusedError``."""
    refused = _scan_error(call, response)
    if refused is not None:
        raise refused
    return finish(call, response)


def verify_scan(request: ScanRequest) -> Call[ScanVerification]:
    body = request.to_json(verify_only=True)
    return Call("POST", "/api/scans", _json(ScanVerification.from_json), body, 120.0)


def start_scan(request: ScanRequest) -> Call[int]:
    def scan_id(doc: Any) -> int:
        if not isinstance(doc, Mapping) or not isinstance(doc.get("id"), int):
            raise errors.ProtocolError(f"POST /api/scans: expected {{'id': int}}, got {doc!r}")
        return int(doc["id"])

    return Call("POST", "/api/scans", _json(scan_id), request.to_json(False), 120.0)


def scan(scan_id: int) -> Call[Scan]:
    return Call("GET", f"/api/scans/{int(scan_id)}", _json(Scan.from_json))


def scans() -> Call[list[Scan]]:
    def parse(doc: Any) -> list[Scan]:
        if not isinstance(doc, Sequence):
            raise errors.ProtocolError(f"GET /api/scans: expected a list, got {doc!r}")
        return [Scan.from_json(s) for s in doc]

    return Call("GET", "/api/scans", _json(parse))


def scan_csv(scan_id: int) -> Call[str]:
    return Call("GET", f"/api/scans/{int(scan_id)}/csv", lambda r: r.text)


def scan_trace(scan_id: int) -> Call[bytes]:
    return Call("GET", f"/api/scans/{int(scan_id)}/trace.h5", lambda r: r.content)


def stop_scan(scan_id: int) -> Call[Ack]:
    return Call("POST", f"/api/scans/{int(scan_id)}/stop", _json(Ack.from_json))
