"""An ophyd-async device for the stage, so bluesky plans (``scan``, ``grid_scan``) drive it.

Needs the ``[bluesky]`` extra (ophyd-async, bluesky). ``Microstage(url)`` has three movable
axes ``x``, ``y`` (µm) and ``gamma`` (µrad). ``axis.set(v)`` sends one REST move with
``wait`` and completes once the console reports the move on target; axes set together
(``grid_scan``) go in one move. ``stop()`` during a move halts the stage, which then
refuses motion until ``reset()``. Each
axis reads the eddy-current pose as its readback (hinted), the console's setpoint, the
simulator's true pose (NaN on hardware) and its on-target flag; the device adds the loop
mode (settable, in the configuration) and the overall on-target flag. Readings follow the
``/ws`` stream; the state a move waited for is applied at once, so a plan reads it.

    async with init_devices():
        stage = Microstage("http://127.0.0.1:8000")
    RE(bp.scan([stage], stage.x, -4, 4, 5))

A scan the console follows by itself (streamed, or a controller's wave generator) is the
flyer ``MicrostageFlyer`` (``server.client.ophyd_flyer``), exported here too.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from functools import cached_property
from typing import Any, Protocol

import httpx
from ophyd_async.core import (
    Device,
    DeviceConnector,
    MovableLogic,
    SignalR,
    SignalRW,
    SoftSignalBackend,
    StandardMovable,
    StandardReadable,
    StrictEnum,
    TimeoutCalculator,
)
from ophyd_async.core import StandardReadableFormat as Format

from server.client._calls import DEFAULT_URL
from server.client.aio import AsyncClient
from server.client.commander import PoseCommander
from server.client.errors import ClientError, DisconnectedError
from server.client.models import Axis, MoveResult, Pose, State

log = logging.getLogger(__name__)

_UNITS: dict[Axis, tuple[str, int]] = {"x": ("um", 4), "y": ("um", 4), "gamma": ("urad", 2)}
_MOVE_TIMEOUT_S = 10.0  # per move when the plan gives none; the console allows up to 60
_RECONNECT_S = (0.2, 5.0)  # the stream's first and longest retry delay


class LoopMode(StrictEnum):
    """The end-effector loop: open (strain gauges only) or closed (eddy-current probes)."""

    OPEN = "open"
    CLOSED = "closed"


def _axis_value(pose: Pose | None, axis: Axis) -> float:
    return math.nan if pose is None else pose.axis(axis)


class _Publisher(Protocol):
    def publish(self, state: State) -> None: ...

    def publish_setpoint(self, setpoint: Pose) -> None: ...


class _Link:
    """The device's client, its move commander, and the stream that keeps readings fresh."""

    def __init__(
        self,
        url: str,
        token: str | None,
        client_name: str,
        transport: httpx.AsyncBaseTransport | None,
    ) -> None:
        self.url, self._token, self._client_name = url, token, client_name
        self._transport = transport
        self._client: AsyncClient | None = None
        self._commander: PoseCommander | None = None
        self._stream_task: asyncio.Task[None] | None = None
        self._last_tick = -1
        self.moves_in_flight = 0
        self.publishers: list[_Publisher] = []

    @property
    def client(self) -> AsyncClient:
        if self._client is None:
            raise DisconnectedError(f"{self.url}: the device is not connected (await connect())")
        return self._client

    async def open(self, timeout_s: float) -> None:
        """Connect in the running event loop (bluesky's): one state read, then the stream."""
        await self.close()
        self._client = AsyncClient(
            self.url, token=self._token, client_name=self._client_name, transport=self._transport
        )
        self._commander = PoseCommander(self._client)
        async with asyncio.timeout(timeout_s):
            self.publish(await self._client.state())
        self._stream_task = asyncio.create_task(self._follow(), name=f"microstage {self.url}")

    async def close(self) -> None:
        task, self._stream_task = self._stream_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        client, self._client = self._client, None
        if client is not None:
            await client.close()

    async def _follow(self) -> None:
        """Apply every streamed state; on a lost stream, retry with a growing delay."""
        delay_s = _RECONNECT_S[0]
        while True:
            try:
                async with self.client.stream() as states:
                    self._last_tick = -1  # a console restarted meanwhile counts ticks anew
                    async for state in states:
                        self.publish(state)
                        delay_s = _RECONNECT_S[0]
            except ClientError as exc:
                log.warning("microstage stream lost (%s); retrying in %.1f s", exc, delay_s)
            await asyncio.sleep(delay_s)
            delay_s = min(2 * delay_s, _RECONNECT_S[1])

    def publish(self, state: State) -> None:
        # A move's answer can arrive before an older streamed frame: never go back in time.
        if state.tick < self._last_tick:
            return
        self._last_tick = state.tick
        for p in self.publishers:
            p.publish(state)

    def publish_move(self, result: MoveResult) -> None:
        if result.state is not None:
            self.publish(result.state)
            return
        for p in self.publishers:
            p.publish_setpoint(result.setpoint)

    async def move_axis(self, axis: Axis, value: float, wait: bool, timeout_s: float) -> None:
        if self._commander is None:
            raise DisconnectedError(f"{self.url}: the device is not connected (await connect())")
        self.moves_in_flight += 1
        try:
            result = await self._commander.move_axis(axis, value, wait=wait, timeout_s=timeout_s)
        finally:
            self.moves_in_flight -= 1
        self.publish_move(result)


class _LinkConnector(DeviceConnector):
    """Opens the REST client and the stream before the children's (soft) signals connect."""

    def __init__(self, link: _Link) -> None:
        self._link = link

    async def connect_real(self, device: Device, timeout: float, force_reconnect: bool) -> None:
        await self._link.open(timeout)
        await super().connect_real(device, timeout, force_reconnect)


class _AxisMove(MovableLogic[float]):
    """A move of one axis: the console's REST move with ``wait``; stop halts the stage."""

    def __init__(
        self, setpoint: SignalRW[float], readback: SignalR[float], link: _Link, axis: Axis
    ) -> None:
        super().__init__(setpoint=setpoint, readback=readback)
        self._link, self._axis = link, axis

    async def ensure_stopped(self) -> None:
        # bluesky stops every axis it moved at the end of each plan: halt (which latches
        # until a reset) only a move still in flight, as after an abort or a pause. The
        # console answers a halt once the loop has applied it: the motion has stopped.
        if self._link.moves_in_flight:
            await self._link.client.halt()

    async def calculate_timeout(self, old_position: float, new_position: float) -> float:
        return _MOVE_TIMEOUT_S

    async def move(self, new_position: float, timeout: TimeoutCalculator) -> None:
        left_s = timeout()
        timeout_s = _MOVE_TIMEOUT_S if left_s is None else min(max(left_s, 0.01), 60.0)
        await self._link.move_axis(self._axis, new_position, True, timeout_s)


def _soft(
    datatype: type[Any], initial: Any, units: str | None = None, precision: int | None = None
) -> SoftSignalBackend[Any]:
    return SoftSignalBackend(datatype, initial, units=units, precision=precision)


class MicrostageAxis(StandardReadable, StandardMovable[float]):
    """One degree of freedom: x or y in µm, gamma in µrad; ``set()`` completes on target."""

    def __init__(self, link: _Link, axis: Axis, name: str = "") -> None:
        self._link, self._axis = link, axis
        units, precision = _UNITS[axis]
        self._readback = _soft(float, math.nan, units, precision)
        self._true = _soft(float, math.nan, units, precision)
        self._on_target = _soft(bool, False)
        self._setpoint = SoftSignalBackend(
            float, math.nan, units=units, precision=precision, setter=self._command
        )
        with self.add_children_as_readables(Format.HINTED_SIGNAL):
            self.readback = SignalR(self._readback)  # the eddy-current probes
        with self.add_children_as_readables(Format.UNCACHED_SIGNAL):
            self.setpoint = SignalRW(self._setpoint)
            self.true = SignalR(self._true)  # the simulator's truth; NaN on hardware
            self.on_target = SignalR(self._on_target)
        link.publishers.append(self)
        super().__init__(name=name)

    @cached_property
    def logic(self) -> _AxisMove:
        return _AxisMove(self.setpoint, self.readback, self._link, self._axis)

    async def _command(self, value: float | None) -> None:
        """A write to ``setpoint`` moves without waiting (``set()`` waits on target)."""
        if value is None:
            raise ValueError(f"{self.name}: a setpoint needs a value")
        await self._link.move_axis(self._axis, value, False, _MOVE_TIMEOUT_S)

    def publish(self, state: State) -> None:
        self._readback.set_value(_axis_value(state.measured, self._axis))
        self._true.set_value(_axis_value(state.true, self._axis))
        self._on_target.set_value(state.on_target_axes[self._axis])
        self.publish_setpoint(state.setpoint)

    def publish_setpoint(self, setpoint: Pose) -> None:
        self._setpoint.set_value(setpoint.axis(self._axis))


class Microstage(StandardReadable):
    """The 3-DOF stage behind a console at ``url``: axes ``x``, ``y``, ``gamma``."""

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        token: str | None = None,
        client_name: str = "ophyd-async",
        name: str = "",
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self._link = _Link(url, token, client_name, transport)
        self._loop_mode = SoftSignalBackend(LoopMode, LoopMode.OPEN, setter=self._switch_loop)
        self._all_on_target = _soft(bool, False)
        with self.add_children_as_readables():
            self.x = MicrostageAxis(self._link, "x")
            self.y = MicrostageAxis(self._link, "y")
            self.gamma = MicrostageAxis(self._link, "gamma")
        with self.add_children_as_readables(Format.UNCACHED_SIGNAL):
            self.on_target = SignalR(self._all_on_target)
        with self.add_children_as_readables(Format.CONFIG_SIGNAL):
            self.loop_mode = SignalRW(self._loop_mode)
        self._link.publishers.append(self)
        super().__init__(name=name, connector=_LinkConnector(self._link))

    @property
    def client(self) -> AsyncClient:
        """The device's REST client (in bluesky's event loop), for calls beyond the signals."""
        return self._link.client

    async def _switch_loop(self, mode: LoopMode | None) -> None:
        if mode is None:
            raise ValueError(f"{self.name}: the loop mode is {[m.value for m in LoopMode]}")
        await self._link.client.set_loop("closed" if mode == LoopMode.CLOSED else "open")

    def publish(self, state: State) -> None:
        self._loop_mode.set_value(LoopMode(state.loop))
        self._all_on_target.set_value(state.on_target)

    def publish_setpoint(self, setpoint: Pose) -> None:
        pass  # the axes hold the setpoint

    async def halt(self) -> None:
        """Stop where the stage is (PI's STP); motion is refused until ``reset()``."""
        await self._link.client.halt()

    async def reset(self) -> None:
        """Clear a halt or a fault; the setpoint becomes where the stage stands."""
        await self._link.client.reset()
        self._link.publish(await self._link.client.state())

    async def close(self) -> None:
        """Stop the stream and the client; ``connect(force_reconnect=True)`` reopens them."""
        await self._link.close()


# The hardware-timed scan as a flyer (prepare, kickoff, complete, collect).
from server.client.ophyd_flyer import MicrostageFlyer, ScanRequest  # noqa: E402

__all__ = ["LoopMode", "Microstage", "MicrostageAxis", "MicrostageFlyer", "ScanRequest"]
