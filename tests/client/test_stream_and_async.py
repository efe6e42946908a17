"""The /ws stream as an iterator, and the asyncio client, against a real console."""

from __future__ import annotations

import asyncio

import pytest

from server.client import AsyncClient, Client, RefusedError, UnauthorizedError


def test_the_stream_yields_states_and_keeps_the_events(client: Client) -> None:
    with client.stream() as states:
        first = states.recv(timeout_s=5.0)
        moved = client.move(1.0, 0.5, -300.0, wait=False)
        arrived = states.wait_for(
            lambda s: s.move_id >= moved.move_id and s.on_target, timeout_s=10.0
        )
    assert arrived.t_s > first.t_s
    assert arrived.setpoint.x_um == pytest.approx(1.0)
    moves = [e for e in states.events if e.kind == "move"]
    assert moves
    assert moves[-1].data["move_id"] == moved.move_id
    assert moves[-1].source.startswith("script:127.0.0.1#pytest-client")  # X-Client named


def test_the_stream_is_an_iterator(client: Client) -> None:
    ticks: list[int] = []
    with client.stream() as states:
        for state in states:  # the first is sent on connecting, then the loop's newest
            ticks.append(state.tick)
            if state.tick > ticks[0] or len(ticks) == 300:  # 300 states: 10 s at 30 Hz
                break
    assert ticks == sorted(ticks)
    assert ticks[-1] > ticks[0]


def test_a_stream_without_its_token_is_unauthorized(
    token_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MICROSTAGE_TOKEN", raising=False)
    with Client(token_url) as c, pytest.raises(UnauthorizedError):
        c.stream().recv(timeout_s=5.0)


def test_the_async_client_moves_streams_and_refuses(live_url: str) -> None:
    async def session() -> None:
        async with AsyncClient(live_url, client_name="pytest-async") as c:
            assert (await c.health()).status == "ok"
            moved = await c.move(2.0, -1.0, -300.0)
            assert moved.state is not None
            assert moved.state.on_target
            with pytest.raises(RefusedError) as info:
                await c.move(30.0, 0.0, -300.0)
            assert info.value.violations
            async with c.stream() as states:
                async with asyncio.timeout(5.0):
                    state = await anext(states)
                    jogged = await c.jog("y", 0.5)
                    async for state in states:
                        if state.move_id >= jogged.move_id:
                            break
            assert state.setpoint.y_um == pytest.approx(-0.5)
            run = await c.start_run(n=1, loop="closed")
            done = await c.wait_run(run.id, timeout_s=60.0)
            assert done.status == "completed"
            assert done.points[0].loop == "closed"

    asyncio.run(session())
