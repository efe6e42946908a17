"""One absolute move for axes commanded together: x, y and γ are one setpoint on the console.

A bluesky ``grid_scan`` sets x and y at once; two REST moves, each holding the other axis
where it was, would race (the later one could carry a stale x). The commander gathers
the axes set while a move is being prepared or in flight into one batch, sends one move
per batch (the axes not in it stay at the console's current setpoint, read just before),
and answers every member of a batch with that move's outcome.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field, replace

from server.client.aio import AsyncClient
from server.client.models import Axis, MoveResult, Pose

_FIELD: dict[Axis, str] = {"x": "x_um", "y": "y_um", "gamma": "gamma_urad"}


@dataclass
class _Batch:
    values: dict[Axis, float] = field(default_factory=dict)
    wait: bool = False
    timeout_s: float = 0.0
    sent: bool = False
    outcome: asyncio.Future[MoveResult] = field(
        default_factory=lambda: asyncio.get_running_loop().create_future()
    )


class PoseCommander:
    """Turns per-axis targets into whole-pose moves of one ``AsyncClient``, one at a time."""

    def __init__(self, client: AsyncClient) -> None:
        self._client = client
        self._lock = asyncio.Lock()
        self._open: _Batch | None = None  # collecting axes, not sent yet

    async def move_axis(
        self, axis: Axis, value: float, *, wait: bool, timeout_s: float
    ) -> MoveResult:
        """Move ``axis`` to ``value`` (µm, or µrad for gamma) with any axes set meanwhile."""
        if axis not in _FIELD:
            raise ValueError(f"axis must be one of {tuple(_FIELD)}, got {axis!r}")
        batch = self._open if self._open is not None else _Batch()
        self._open = batch
        batch.values[axis] = value
        batch.wait = batch.wait or wait
        batch.timeout_s = max(batch.timeout_s, timeout_s)
        async with self._lock:
            if not batch.sent:
                await self._send(batch)
        return await batch.outcome

    async def _send(self, batch: _Batch) -> None:
        batch.sent = True
        try:
            base = (await self._client.state()).setpoint
            if self._open is batch:  # from here on, a newly set axis starts the next batch
                self._open = None
            fields = {_FIELD[a]: v for a, v in batch.values.items()}
            target: Pose = replace(base, **fields)
            result = await self._client.move(
                target.x_um, target.y_um, target.gamma_urad, batch.wait, batch.timeout_s
            )
        except asyncio.CancelledError:
            batch.outcome.cancel()
            raise
        except Exception as exc:
            batch.outcome.set_exception(exc)
        else:
            batch.outcome.set_result(result)
        finally:
            if self._open is batch:
                self._open = None
