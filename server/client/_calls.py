"""Each API call once, as data: what to send and how to read the answer.

The sync and the async client only carry a ``Call`` over their own httpx client, so the
routes, the JSON shapes and the mapping of statuses to exceptions live here alone.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import httpx

from server.client import errors
from server.client.models import (
    AXES,
    Ack,
    Axis,
    CheckResult,
    Health,
    LoopMode,
    MoveResult,
    State,
    violations,
)
from server.client.runs import Run, RunSummary

T = TypeVar("T")

DEFAULT_URL = "http://127.0.0.1:8000"
TOKEN_ENV = "MICROSTAGE_TOKEN"
_WAIT_MARGIN_S = 10.0  # the HTTP timeout of a waited move is its timeout_s plus this
_MAX_WAIT_S = 60.0  # the server's bound on timeout_s


@dataclass(frozen=True)
class Call(Generic[T]):
    """One request and the parser of its successful answer's body."""

    method: str
    path: str
    parse: Callable[[httpx.Response], T]
    json: Mapping[str, Any] | None = None
    timeout_s: float | None = None  # None: the client's default


def headers(token: str | None, client_name: str | None) -> dict[str, str]:
    """``X-Client`` names the script in the event log; the token comes from the environment."""
    name = client_name or Path(sys.argv[0] or "python").name or "python"
    out = {"X-Client": f"{name} (microstage client)"[:64], "Accept": "application/json"}
    token = token if token is not None else os.environ.get(TOKEN_ENV) or None
    if token:
        out["Authorization"] = f"Bearer {token}"
    return out


def _json(parse: Callable[[Any], T]) -> Callable[[httpx.Response], T]:
    def read(response: httpx.Response) -> T:
        try:
            body = response.json()
        except ValueError as exc:
            raise errors.ProtocolError(f"the answer is not JSON: {response.text[:200]!r}") from exc
        return parse(body)

    return read


def _finite(**values: float) -> None:
    """Refuse a NaN or an infinity here: JSON cannot carry one, the server would say 422."""
    for name, value in values.items():
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise TypeError(f"{name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")


def _pose(x_um: float, y_um: float, gamma_urad: float) -> dict[str, float]:
    _finite(x_um=x_um, y_um=y_um, gamma_urad=gamma_urad)
    return {"x_um": float(x_um), "y_um": float(y_um), "gamma_urad": float(gamma_urad)}


def move(
    x_um: float,
    y_um: float,
    gamma_urad: float,
    wait: bool,
    timeout_s: float,
    controller_record: bool = False,
) -> Call[MoveResult]:
    _finite(timeout_s=timeout_s)
    if not 0 < timeout_s <= _MAX_WAIT_S:
        raise ValueError(f"timeout_s must be in (0, {_MAX_WAIT_S:g}] s, got {timeout_s!r}")
    body: dict[str, Any] = {
        **_pose(x_um, y_um, gamma_urad), "wait": bool(wait), "timeout_s": float(timeout_s),
        **({"controller_record": True} if controller_record else {}),
    }  # fmt: skip
    http_timeout_s = timeout_s + _WAIT_MARGIN_S if wait else None
    return Call("POST", "/api/move", _json(MoveResult.from_json), body, http_timeout_s)


def move_trace(move_id: int) -> Call[dict[str, Any]]:
    """A move's recorded ticks as the JSON of ``GET /api/moves/{move_id}/trace``."""
    if isinstance(move_id, bool) or not isinstance(move_id, int) or move_id < 1:
        raise ValueError(f"move_id must be a positive integer, got {move_id!r}")

    def parse(body: Any) -> dict[str, Any]:
        if not isinstance(body, dict) or "columns" not in body:
            raise errors.ProtocolError(f"not a move trace: {str(body)[:200]!r}")
        return body

    return Call("GET", f"/api/moves/{move_id}/trace", _json(parse))


def jog(axis: Axis, step: float) -> Call[MoveResult]:
    if axis not in AXES:
        raise ValueError(f"axis must be one of {AXES}, got {axis!r}")
    _finite(step=step)
    body = {"axis": axis, "step": float(step)}
    return Call("POST", "/api/jog", _json(MoveResult.from_json), body)


def check(x_um: float, y_um: float, gamma_urad: float) -> Call[CheckResult]:
    body = _pose(x_um, y_um, gamma_urad)
    return Call("POST", "/api/check", _json(CheckResult.from_json), body)


def state() -> Call[State]:
    return Call("GET", "/api/state", _json(State.from_json))


def health() -> Call[Health]:
    return Call("GET", "/api/health", _json(Health.from_json))


def set_loop(mode: LoopMode) -> Call[Ack]:
    if mode not in ("open", "closed"):
        raise ValueError(f"mode must be 'open' or 'closed', got {mode!r}")
    return Call("PUT", "/api/loop", _json(Ack.from_json), {"mode": mode})


def halt() -> Call[Ack]:
    return Call("POST", "/api/halt", _json(Ack.from_json))


def reset() -> Call[Ack]:
    return Call("POST", "/api/reset", _json(Ack.from_json))


def start_run(
    n: int, seed: int, loop: str, settle_timeout_s: float, settle_s: float = 0.3
) -> Call[int]:
    _finite(settle_timeout_s=settle_timeout_s, settle_s=settle_s)
    body = {
        "kind": "random_points",
        "n": int(n),
        "seed": int(seed),
        "loop": loop,
        "settle_timeout_s": float(settle_timeout_s),
        "settle_s": float(settle_s),
    }

    def run_id(doc: Any) -> int:
        if not isinstance(doc, Mapping) or not isinstance(doc.get("id"), int):
            raise errors.ProtocolError(f"POST /api/runs: expected {{'id': int}}, got {doc!r}")
        return int(doc["id"])

    return Call("POST", "/api/runs", _json(run_id), body)


def runs() -> Call[list[RunSummary]]:
    def parse(doc: Any) -> list[RunSummary]:
        if not isinstance(doc, list):
            raise errors.ProtocolError(f"GET /api/runs: expected a list, got {doc!r}")
        return [RunSummary.from_json(r) for r in doc]

    return Call("GET", "/api/runs", _json(parse))


def run(run_id: int) -> Call[Run]:
    return Call("GET", f"/api/runs/{int(run_id)}", _json(Run.from_json))


def run_csv(run_id: int) -> Call[str]:
    return Call("GET", f"/api/runs/{int(run_id)}/csv", lambda r: r.text)


def cancel_run(run_id: int) -> Call[Ack]:
    return Call("POST", f"/api/runs/{int(run_id)}/cancel", _json(Ack.from_json))


def finish(call: Call[T], response: httpx.Response) -> T:
    """The parsed answer, or the typed exception its status stands for."""
    if response.is_success:
        return call.parse(response)
    raise error_for(call, response)


def error_for(call: Call[Any], response: httpx.Response) -> errors.ClientError:
    where = f"{call.method} {call.path}"
    try:
        body: Any = response.json()
    except ValueError:
        body = {"detail": response.text[:200]}
    if not isinstance(body, Mapping):
        body = {"detail": str(body)}
    detail, name, status = body.get("detail"), body.get("error"), response.status_code
    if status == 422:
        reasons = detail if isinstance(detail, list) else [detail]
        return errors.InvalidRequestError(f"{where}: invalid request: {reasons}", reasons=reasons)
    message = f"{where}: {status} {detail}"
    kwargs: dict[str, Any] = {"status_code": status, "error": name, "detail": str(detail)}
    if status == 409:
        return errors.RefusedError(message, violations=violations(body, "error"), **kwargs)
    by_status: dict[int, type[errors.ClientError]] = {
        401: errors.UnauthorizedError,
        404: errors.NotFoundError,
        408: errors.MoveTimeoutError,
        503: errors.DisconnectedError,
    }
    return by_status.get(status, errors.ServerError)(message, **kwargs)


def unreachable(call: Call[Any], url: str, exc: httpx.TransportError) -> errors.ClientError:
    """No answer at all: a refused connection, a reset, or an HTTP timeout."""
    return errors.DisconnectedError(f"{call.method} {url}{call.path}: no answer ({exc!r})")
