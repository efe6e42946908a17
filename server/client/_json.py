"""Reading JSON answers: a missing or mistyped field is a ``ProtocolError`` naming it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar, cast

from server.client.errors import ProtocolError

_T = TypeVar("_T")
Json = Mapping[str, Any]


def obj(value: object, what: str) -> Json:
    if not isinstance(value, Mapping):
        raise ProtocolError(f"{what}: expected a JSON object, got {type(value).__name__}")
    return cast(Json, value)


def req(doc: Json, key: str, kind: type[_T], what: str) -> _T:
    """``doc[key]``, checked against ``kind``; an int is accepted where a float is asked."""
    if key not in doc:
        raise ProtocolError(f"{what}: the server's answer has no field {key!r}")
    value = doc[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise ProtocolError(f"{what}.{key}: expected {kind.__name__}, got {value!r}")
    return value


def opt(doc: Json, key: str, kind: type[_T], what: str) -> _T | None:
    return None if doc.get(key) is None else req(doc, key, kind, what)


def floats(doc: Json, key: str, what: str) -> tuple[float, ...]:
    values = req(doc, key, list, what)
    return tuple(req({"v": v}, "v", float, f"{what}.{key}") for v in values)


def unknown_fields(doc: Json, known: tuple[str, ...]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k not in known}
