"""The event log's history: moves, jogs, loop changes, halts, refusals, faults and runs.

The page shows the live events from ``/ws`` and fills the pane from here on load and after
a reconnect. ``seq`` here is the store's event id, which keeps growing across restarts
(the bus's in-memory ``seq`` on ``/ws`` starts again at 1 with each process).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool

from server.web_process.api.deps import StoreDep

router = APIRouter(prefix="/api", tags=["events"])

MAX_LIMIT = 1000


class EventOut(BaseModel):
    seq: int
    wall_s: float
    kind: str
    source: str
    data: dict[str, Any]


@router.get("/events", response_model=list[EventOut])
async def events(
    store: StoreDep,
    since_seq: Annotated[int, Query(ge=0, description="only events after this id")] = 0,
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = 200,
) -> list[EventOut]:
    """Logged events newest first, at most ``limit``, only those after ``since_seq``."""
    rows = await run_in_threadpool(store.events, limit)
    return [
        EventOut(
            seq=r["id"], wall_s=r["wall_s"], kind=r["kind"], source=r["source"], data=r["data"]
        )
        for r in rows
        if r["id"] > since_seq
    ]
