"""Runs of the Tables II/III protocol as objects: a summary, its points, its mean errors."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from server.client._json import Json, obj, opt, req
from server.client.errors import ProtocolError
from server.client.models import Pose

RUN_STATUSES = ("running", "completed", "cancelled", "failed", "interrupted")


@dataclass(frozen=True)
class RunPoint:
    """One visited point: desired pose, one probe reading, the truth (simulator), |errors|."""

    loop: str
    idx: int
    desired: Pose
    measured: Pose | None
    true: Pose | None
    abs_error: Pose | None
    true_abs_error: Pose | None
    settled: bool
    t_s: float

    @classmethod
    def from_json(cls, value: object, what: str = "point") -> RunPoint:
        doc = obj(value, what)
        return cls(
            loop=req(doc, "loop", str, what),
            idx=req(doc, "idx", int, what),
            desired=Pose.from_json(doc.get("desired"), f"{what}.desired"),
            measured=Pose.maybe(doc.get("measured"), f"{what}.measured"),
            true=Pose.maybe(doc.get("true"), f"{what}.true"),
            abs_error=Pose.maybe(doc.get("abs_error"), f"{what}.abs_error"),
            true_abs_error=Pose.maybe(doc.get("true_abs_error"), f"{what}.true_abs_error"),
            settled=req(doc, "settled", bool, what),
            t_s=req(doc, "t_s", float, what),
        )


def _summary_fields(doc: Json, what: str) -> dict[str, Any]:
    status = req(doc, "status", str, what)
    if status not in RUN_STATUSES:
        raise ProtocolError(f"{what}.status: unknown run status {status!r}")
    return {
        "id": req(doc, "id", int, what),
        "kind": req(doc, "kind", str, what),
        "status": status,
        "n": req(doc, "n", int, what),
        "seed": req(doc, "seed", int, what),
        "loop": req(doc, "loop", str, what),
        "source": str(doc.get("source", "")),
        "created_s": req(doc, "created_s", float, what),
        "finished_s": opt(doc, "finished_s", float, what),
        "message": opt(doc, "message", str, what),
        "points_done": req(doc, "points_done", int, what),
    }


@dataclass(frozen=True)
class RunSummary:
    """A run as ``GET /api/runs`` lists it; ``status`` is one of ``RUN_STATUSES``."""

    id: int
    kind: str
    status: str
    n: int
    seed: int
    loop: str
    source: str
    created_s: float
    finished_s: float | None
    message: str | None
    points_done: int

    @property
    def running(self) -> bool:
        return self.status == "running"

    @classmethod
    def from_json(cls, value: object, what: str = "run") -> RunSummary:
        return cls(**_summary_fields(obj(value, what), what))


def _per_loop(doc: Json, key: str, what: str) -> Mapping[str, Pose]:
    means = obj(doc.get(key, {}), f"{what}.{key}")
    return {mode: Pose.from_json(p, f"{what}.{key}.{mode}") for mode, p in means.items()}


@dataclass(frozen=True)
class Run(RunSummary):
    """A run with its points so far and mean |errors| per loop mode beside the paper's."""

    points: tuple[RunPoint, ...] = ()
    mean_abs_error: Mapping[str, Pose] | None = None
    mean_true_abs_error: Mapping[str, Pose] | None = None
    paper_mean_abs_error: Mapping[str, Pose] | None = None

    @classmethod
    def from_json(cls, value: object, what: str = "run") -> Run:
        doc = obj(value, what)
        points = req(doc, "points", list, what)
        return cls(
            **_summary_fields(doc, what),
            points=tuple(RunPoint.from_json(p, f"{what}.points") for p in points),
            mean_abs_error=_per_loop(doc, "mean_abs_error", what),
            mean_true_abs_error=_per_loop(doc, "mean_true_abs_error", what),
            paper_mean_abs_error=_per_loop(doc, "paper_mean_abs_error", what),
        )
