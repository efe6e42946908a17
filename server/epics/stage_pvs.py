"""The PVs beside the motor records: the loop, HALT, on target, connection, control, poses.

``PREFIX:`` is the IOC's prefix; axis names are X, Y and GAMMA (µm, µm, µrad).

| PV | type | what |
|---|---|---|
| ``LOOP`` | enum open/closed | the end-effector loop; a put switches it |
| ``HALT`` | enum RUN/HALT | 1 while halted; a put of 1 halts (always accepted) |
| ``RESET`` | long | a put of 1 clears a halt or a fault |
| ``ON_TARGET``, ``X:ON_TARGET``… | enum NO/YES | the stage, and each axis (PI's ONT?) |
| ``CONNECTED`` | enum NO/YES | the stage process answers and its device is connected |
| ``FAULT`` | string | the stage's fault, empty when none |
| ``CONTROL`` | string | who is in control (an identity), empty when free |
| ``CLAIM``, ``RELEASE`` | long | a put of 1 takes control while free, or gives it up |
| ``REFUSAL`` | string | the IOC's last refused request, in the stage's words |
| ``X:MEASURED``… | double | the probes' pose (one reading) |
| ``X:COMMANDED``… | double | the commanded setpoint |

Strings are CHAR arrays (``caget -S``; Phoebus shows them with format "string"), long enough
for a refusal's whole text; a STRING would cut it at 40 characters.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

from caproto import ChannelType
from caproto.server import PVSpec

from server.common.snapshot import StateSnapshot
from server.epics.motor import AXES

_TEXT_CHARS = 400
NO_YES = ("NO", "YES")
Put = Callable[[Any, Any], Awaitable[Any]]


def _pv(name: str, value: Any, put: Put | None = None, **kwargs: Any) -> Any:
    return PVSpec(name=name, value=value, put=put, read_only=put is None, **kwargs).create(None)


def _enum(name: str, strings: tuple[str, ...], put: Put | None = None) -> Any:
    return _pv(name, strings[0], put, dtype=ChannelType.ENUM,
               cls_kwargs={"enum_strings": strings})  # fmt: skip


def _text(name: str) -> Any:
    return _pv(name, "", dtype=ChannelType.CHAR, max_length=_TEXT_CHARS,
               cls_kwargs={"string_encoding": "utf-8"})  # fmt: skip


def fit_text(value: str) -> str:
    """``value`` cut to what a text PV holds (UTF-8 bytes, one left for the terminator)."""
    return value.encode("utf-8")[: _TEXT_CHARS - 1].decode("utf-8", "ignore")


class StagePvs:
    """The stage-wide PVs of ``prefix``; ``actions`` maps LOOP, HALT, RESET, CLAIM, RELEASE
    to the IOC's coroutines (each takes the value put)."""

    def __init__(self, prefix: str, actions: dict[str, Callable[[Any], Awaitable[None]]]) -> None:
        def acting(name: str, answer: Callable[[Any], Any] = lambda v: v) -> Put:
            async def put(instance: Any, value: Any) -> Any:
                await actions[name](value)
                return answer(value)

            return put

        p = prefix
        self.loop = _enum(f"{p}LOOP", ("open", "closed"), acting("LOOP"))
        self.halt = _enum(f"{p}HALT", ("RUN", "HALT"), acting("HALT"))
        self.reset = _pv(f"{p}RESET", 0, acting("RESET", lambda v: 0))
        self.claim = _pv(f"{p}CLAIM", 0, acting("CLAIM", lambda v: 0))
        self.release = _pv(f"{p}RELEASE", 0, acting("RELEASE", lambda v: 0))
        self.on_target = _enum(f"{p}ON_TARGET", NO_YES)
        self.axis_on_target = [_enum(f"{p}{n}:ON_TARGET", NO_YES) for n, _, _ in AXES]
        self.connected = _enum(f"{p}CONNECTED", NO_YES)
        self.fault = _text(f"{p}FAULT")
        self.control = _text(f"{p}CONTROL")
        self.refusal = _text(f"{p}REFUSAL")
        self.measured = [self._pose_pv(f"{p}{n}:MEASURED", u, k) for n, u, k in AXES]
        self.commanded = [self._pose_pv(f"{p}{n}:COMMANDED", u, k) for n, u, k in AXES]
        self._posted: dict[str, Any] = {}

    @staticmethod
    def _pose_pv(name: str, unit: str, precision: int) -> Any:
        return _pv(name, 0.0, cls_kwargs={"units": unit, "precision": precision})

    @property
    def pvdb(self) -> dict[str, Any]:
        every = [self.loop, self.halt, self.reset, self.claim, self.release, self.on_target,
                 *self.axis_on_target, self.connected, self.fault, self.control, self.refusal,
                 *self.measured, *self.commanded]  # fmt: skip
        return {pv.pvname: pv for pv in every}

    async def post(self, pv: Any, value: Any) -> None:
        """Write ``pv`` (its monitors fire) only when its value changed."""
        if isinstance(value, str) and pv.data_type == ChannelType.CHAR:
            value = fit_text(value)
        if self._posted.get(pv.pvname) != value:
            self._posted[pv.pvname] = value
            await pv.write(value, verify_value=False)

    async def follow(self, snap: StateSnapshot, slow: bool) -> None:
        """The snapshot's flags at once; the poses at the monitor rate (``slow``)."""
        await self.post(self.loop, snap.mode)
        await self.post(self.halt, "HALT" if snap.halted else "RUN")
        await self.post(self.on_target, NO_YES[snap.on_target])
        for pv, on in zip(self.axis_on_target, snap.on_target_axes, strict=True):
            await self.post(pv, NO_YES[on])
        await self.post(self.connected, NO_YES[snap.connected])
        await self.post(self.fault, snap.fault or "")
        if slow:
            for pv, value in zip(self.commanded, snap.setpoint, strict=True):
                await self.post(pv, value)
            if snap.measured is not None:
                for pv, value in zip(self.measured, snap.measured, strict=True):
                    await self.post(pv, value)

    async def down(self) -> None:
        """The stage process is not answering: not connected, and nothing on target."""
        await self.post(self.connected, "NO")
        await self.post(self.on_target, "NO")
        for pv in self.axis_on_target:
            await self.post(pv, "NO")
