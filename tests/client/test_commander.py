"""PoseCommander: axes set together become one move; later ones start from the fresh setpoint."""

from __future__ import annotations

import asyncio
from typing import Any, cast

import pytest

from server.client import AsyncClient, MoveResult, Pose, RefusedError
from server.client.commander import PoseCommander


class FakeConsole:
    """Just what the commander calls: ``state().setpoint`` and ``move``; state reads gated."""

    def __init__(self) -> None:
        self.setpoint = Pose(0.0, 0.0, -382.0)
        self.moves: list[tuple[float, float, float, bool]] = []
        self.gate = asyncio.Event()
        self.reading = asyncio.Event()
        self.refuse = False

    async def state(self) -> Any:
        self.reading.set()
        await self.gate.wait()
        return type("S", (), {"setpoint": self.setpoint})()

    async def move(
        self, x_um: float, y_um: float, gamma_urad: float, wait: bool, timeout_s: float
    ) -> MoveResult:
        if self.refuse:
            raise RefusedError("unreachable pose: PZT2")
        self.moves.append((x_um, y_um, gamma_urad, wait))
        self.setpoint = Pose(x_um, y_um, gamma_urad)
        return MoveResult(len(self.moves), self.setpoint, (0.0, 0.0, 0.0), wait, None)


def _run(scenario: Any) -> None:
    asyncio.run(asyncio.wait_for(scenario(), timeout=10.0))


def test_axes_set_before_the_move_is_sent_go_together() -> None:
    async def scenario() -> None:
        console = FakeConsole()
        commander = PoseCommander(cast(AsyncClient, console))
        x = asyncio.create_task(commander.move_axis("x", 3.0, wait=True, timeout_s=5.0))
        await console.reading.wait()  # x's move is being prepared
        y = asyncio.create_task(commander.move_axis("y", -2.0, wait=False, timeout_s=1.0))
        await asyncio.sleep(0)  # y joins the open batch
        console.gate.set()
        rx, ry = await asyncio.gather(x, y)
        assert console.moves == [(3.0, -2.0, -382.0, True)]
        assert rx is ry

    _run(scenario)


def test_an_axis_set_after_the_move_left_starts_from_its_setpoint() -> None:
    async def scenario() -> None:
        console = FakeConsole()
        console.gate.set()
        commander = PoseCommander(cast(AsyncClient, console))
        await commander.move_axis("x", 3.0, wait=True, timeout_s=5.0)
        console.setpoint = Pose(3.0, 1.0, -382.0)  # someone jogged y meanwhile
        await commander.move_axis("gamma", -400.0, wait=True, timeout_s=5.0)
        assert console.moves == [(3.0, 0.0, -382.0, True), (3.0, 1.0, -400.0, True)]

    _run(scenario)


def test_every_member_of_a_refused_batch_sees_the_refusal() -> None:
    async def scenario() -> None:
        console = FakeConsole()
        console.refuse = True
        commander = PoseCommander(cast(AsyncClient, console))
        x = asyncio.create_task(commander.move_axis("x", 30.0, wait=True, timeout_s=5.0))
        await console.reading.wait()
        y = asyncio.create_task(commander.move_axis("y", 0.0, wait=True, timeout_s=5.0))
        await asyncio.sleep(0)
        console.gate.set()
        results = await asyncio.gather(x, y, return_exceptions=True)
        assert all(isinstance(r, RefusedError) for r in results)
        with pytest.raises(ValueError, match="axis"):
            await commander.move_axis("z", 0.0, wait=True, timeout_s=1.0)  # type: ignore[arg-type]

    _run(scenario)
