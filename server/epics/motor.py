"""One axis of the stage as an EPICS motor record: ``PREFIX:X``, ``PREFIX:Y``, ``PREFIX:GAMMA``.

caproto's motor record carries the whole field set of the motor module's ``motorRecord.dbd``
(what ophyd's ``EpicsMotor`` and ophyd-async's ``Motor`` connect to); this module gives the
fields that mean something here their behaviour and leaves the rest at their defaults.

- ``.VAL`` put: an absolute move of this axis, the other two held at the commanded setpoint.
  Admitted, it drops ``.DMOV`` to 0 and completes (the put's callback) once the stage is on
  target; refused, ``.VAL`` keeps its old value, ``.DMOV`` stays 1, ``.LVIO`` is 1 for an
  unreachable pose, ``.RBV`` carries a MINOR alarm (ophyd-async's ``MotorAlarmError``) and
  ``PREFIX:REFUSAL`` says why. The next admitted move clears both.
- ``.STOP`` 1 while the stage moves halts it (the console's halt, at once: all three axes,
  one platform) and then clears the halt, so the record takes the next move, as a motor
  record's STOP does (ophyd-async sends one before every move); while nothing moves it does
  nothing. ``.SPMG`` Stop or Pause is the latching halt (``PREFIX:HALT``); Go or Move resets
  a halted stage; it reads Stop while the stage is halted.
- ``.TWF``/``.TWR``: a move of ``.TWV`` up or down from the commanded setpoint (tweaks back
  to back add up).
- ``.HLM``/``.LLM``/``.DHLM``/``.DLLM``: the reach from the setpoint (``server.epics.limits``);
  ``.HLS``/``.LLS`` are 1 while the setpoint stands at that reach. Read-only: the workspace
  sets them.
- ``.VELO``: the controller's move-shaping limit seen along this axis; a put sets that limit
  (for all three axes: it is the PZTs'). ``.VMAX``: the amplifiers' slew along this axis.
  ``.ACCL``: the time the shaping takes to reach ``.VELO``.
- ``.RDBD``: the controller's on-target tolerance of this axis. ``.RBV``: the pose the
  on-target decision sees (the filtered probe estimate), on the same clock as ``.DMOV``.
- ``.MSTA``: the motor record's status bits (done, moving, closed loop, encoder present,
  problem, communication error, limit switches, homed: a piezo has no home to lose).
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

from caproto import AlarmSeverity, AlarmStatus
from caproto.server import PVSpec

log = logging.getLogger(__name__)

# name, engineering unit (EGU holds ASCII), display precision (nm, 0.01 µrad)
AXES: tuple[tuple[str, str, int], ...] = (("X", "um", 3), ("Y", "um", 3), ("GAMMA", "urad", 2))
SETTLE_TIMEOUT_S = 5.0  # an admitted move not on target by then fails its put
_AT_REACH = 1e-6  # a setpoint this close to its reach stands at the limit (µm or µrad)

# Motor record status bits (motor module's motor.h, msta_field), 0-based.
MSTA_DIRECTION, MSTA_DONE, MSTA_PLUS_LS = 1 << 0, 1 << 1, 1 << 2
MSTA_POSITION, MSTA_PRESENT, MSTA_PROBLEM = 1 << 5, 1 << 8, 1 << 9
MSTA_MOVING, MSTA_GAIN, MSTA_COMM_ERR = 1 << 10, 1 << 11, 1 << 12
MSTA_MINUS_LS, MSTA_HOMED = 1 << 13, 1 << 14


@dataclass(frozen=True)
class Refused:
    """Why the stage refused a move; ``limit`` when the pose is outside the workspace."""

    reason: str
    limit: bool


class Commands(Protocol):
    """What a record asks of the IOC (``server.epics.ioc.StageIoc``)."""

    async def move_axis(self, axis: int, value: float) -> int | Refused: ...

    async def jog_axis(self, axis: int, step: float) -> int | Refused: ...

    async def halt(self) -> None: ...

    async def stop(self) -> None: ...

    async def reset(self) -> None: ...

    async def set_speed(self, axis: int, speed_per_s: float) -> None: ...


@dataclass(frozen=True)
class AxisView:
    """What one record shows, computed by the IOC from the latest snapshot."""

    setpoint: float
    readback: float
    reach: tuple[float, float] | None  # None: the setpoint itself is outside the stroke
    velocity: float
    max_velocity: float
    accel_s: float
    deadband: float
    on_target: bool  # this axis, as PI's ONT?
    moving: bool  # the stage is moving and this axis is not on target
    settled: bool  # the last move the loop applied is over (on target, halted, faulted)
    applied_id: int  # the last move the loop has applied
    halted: bool
    closed_loop: bool
    has_probes: bool
    problem: bool  # faulted
    connected: bool


class AxisRecord:
    """The motor record of axis ``axis`` (0 x, 1 y, 2 γ); see the module docstring."""

    def __init__(self, prefix: str, axis: int, commands: Commands) -> None:
        name, egu, precision = AXES[axis]
        self.axis = axis
        self.pvname = f"{prefix}{name}"
        self._commands = commands
        spec = PVSpec(
            name=self.pvname,
            value=0.0,
            record="motor",
            put=self._put_val,
            doc=f"the stage's {name} axis ({egu})",
            cls_kwargs={"precision": precision, "units": egu},
        )
        self.pv: Any = spec.create(group=None)
        self.fields: dict[str, Any] = self.pv.fields
        self._egu = egu
        self._latest_id = 0  # the last move this record had admitted
        self._waiters: list[asyncio.Future[None]] = []
        self._posted: dict[str, Any] = {}
        self._direction_up = True
        self._alarmed = False
        self._hook("STOP", self._put_stop)
        self._hook("SPMG", self._put_spmg)
        self._hook("TWF", self._put_tweak_up)
        self._hook("TWR", self._put_tweak_down)
        self._hook("VELO", self._put_velo)
        for fixed in ("HLM", "LLM", "DHLM", "DLLM", "VMAX", "ACCL", "RDBD"):
            self._hook(fixed, _refuse_put(self.pvname, fixed))

    def _hook(self, field: str, putter: Any) -> None:
        self.fields[field].putter = putter

    async def start(self) -> None:
        """The fields that never change: units, precision, a piezo's single resolution."""
        for field, value in (("EGU", self._egu), ("MRES", 1e-6), ("ERES", 1e-6)):
            await self.fields[field].write(value, verify_value=False)
        await self._post("TWV", 0.1, force=True)
        await self._post("DMOV", 1, force=True)

    # --- puts from Channel Access -------------------------------------------------------

    async def _put_val(self, instance: Any, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError(f"{self.pvname}.VAL must be finite")
        previous = float(self.pv.value)
        outcome = await self._commands.move_axis(self.axis, value)
        if isinstance(outcome, Refused):
            await self._refused(outcome)
            return previous
        self._direction_up = value >= previous
        await self._until_settled(await self._admitted(outcome))
        return value

    async def _put_tweak(self, value: int, sign: float) -> int:
        if value:
            step = sign * float(self.fields["TWV"].value)
            outcome = await self._commands.jog_axis(self.axis, step)
            if isinstance(outcome, Refused):
                await self._refused(outcome)
            else:
                self._direction_up = sign > 0
                await self._admitted(outcome)
        return 0

    async def _put_tweak_up(self, instance: Any, value: int) -> int:
        return await self._put_tweak(value, 1.0)

    async def _put_tweak_down(self, instance: Any, value: int) -> int:
        return await self._put_tweak(value, -1.0)

    async def _put_stop(self, instance: Any, value: int) -> int:
        if value:
            await self._commands.stop()
        return 0

    async def _put_spmg(self, instance: Any, value: str) -> str:
        if value in ("Stop", "Pause"):
            await self._commands.halt()
        else:  # Go, Move: resume a halted stage from where it holds
            await self._commands.reset()
        return value

    async def _put_velo(self, instance: Any, value: float) -> float:
        vmax = float(self.fields["VMAX"].value)
        if not (math.isfinite(value) and 0 < value <= vmax):
            raise ValueError(f"{self.pvname}.VELO must be > 0 and <= VMAX {vmax:g}")
        await self._commands.set_speed(self.axis, value)
        return value

    # --- a move's life --------------------------------------------------------------------

    async def _admitted(self, move_id: int) -> asyncio.Future[None]:
        self._latest_id = move_id
        done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append(done)
        await self._post("LVIO", 0)
        await self._post("DMOV", 0)
        await self._post("MOVN", 1)
        if self._alarmed:
            self._alarmed = False
            await self._readback(float(self.fields["RBV"].value), force=True)
        return done

    async def _until_settled(self, done: asyncio.Future[None]) -> None:
        try:
            async with asyncio.timeout(SETTLE_TIMEOUT_S):
                await asyncio.shield(done)
        except TimeoutError:
            raise TimeoutError(
                f"{self.pvname} not on target within {SETTLE_TIMEOUT_S:g} s"
            ) from None

    async def _refused(self, refusal: Refused) -> None:
        if refusal.limit:
            await self._post("LVIO", 1)
        self._alarmed = True
        await self._readback(float(self.fields["RBV"].value), force=True)

    def release(self, why: str) -> None:
        """Fail every put waiting for its move (the stage process is gone: no word will come)."""
        waiters, self._waiters = self._waiters, []
        for done in waiters:
            if not done.done():
                done.set_exception(ConnectionError(f"{self.pvname}: {why}"))

    # --- the stage's state into the fields -----------------------------------------------

    @property
    def waiting(self) -> bool:
        """A put to VAL waits for its move."""
        return bool(self._waiters)

    def will_settle(self, view: AxisView) -> bool:
        """True when this view ends the record's move (its RBV must come with it)."""
        return bool(self._waiters) and view.settled and view.applied_id >= self._latest_id

    async def follow(self, view: AxisView, slow: bool) -> None:
        """Post what changed: DMOV, MOVN, SPMG, MSTA at once; readbacks and limits when
        ``slow`` (the monitor rate) or when a move ends."""
        ends = self.will_settle(view)
        waiting = bool(self._waiters) and not ends
        if slow or ends:
            await self._readback(view.readback)
            await self._limits(view)
        moving = waiting or view.moving
        await self._post("DMOV", int(not moving))
        await self._post("MOVN", int(moving))
        await self._post("SPMG", "Stop" if view.halted else "Go")
        await self._post("MSTA", self._status(view, moving))
        if not waiting and view.applied_id >= self._latest_id:
            await self._post_val(view.setpoint)  # moves from other clients show here too
        if ends:
            waiters, self._waiters = self._waiters, []
            for done in waiters:
                if not done.done():
                    done.set_result(None)

    async def _post_val(self, setpoint: float) -> None:
        if float(self.pv.value) != setpoint:
            await self.pv.write(setpoint, verify_value=False)
        await self._post("DVAL", setpoint)

    async def _readback(self, value: float, force: bool = False) -> None:
        severity = AlarmSeverity.MINOR_ALARM if self._alarmed else AlarmSeverity.NO_ALARM
        status = AlarmStatus.SOFT if self._alarmed else AlarmStatus.NO_ALARM
        if force or self._posted.get("RBV") != value:
            self._posted["RBV"] = value
            await self.fields["RBV"].write(
                value, verify_value=False, severity=severity, status=status
            )
        await self._post("DRBV", value)
        await self._post("DIFF", float(self.pv.value) - value)

    async def _limits(self, view: AxisView) -> None:
        lo, hi = view.reach if view.reach is not None else (view.setpoint, view.setpoint)
        for field, value in (("HLM", hi), ("DHLM", hi), ("LLM", lo), ("DLLM", lo)):
            await self._post(field, value)
        await self._post("HLS", int(hi - view.setpoint <= _AT_REACH))
        await self._post("LLS", int(view.setpoint - lo <= _AT_REACH))
        for field, value in (
            ("VELO", view.velocity),
            ("VMAX", view.max_velocity),
            ("ACCL", view.accel_s),
            ("RDBD", view.deadband),
        ):
            await self._post(field, value)

    def _status(self, view: AxisView, moving: bool) -> int:
        bits = MSTA_GAIN | MSTA_HOMED
        flags = (
            (self._direction_up, MSTA_DIRECTION),
            (not moving, MSTA_DONE),
            (moving, MSTA_MOVING),
            (view.closed_loop, MSTA_POSITION),
            (view.has_probes, MSTA_PRESENT),
            (view.problem or view.halted, MSTA_PROBLEM),
            (not view.connected, MSTA_COMM_ERR),
            (self._posted.get("HLS") == 1, MSTA_PLUS_LS),
            (self._posted.get("LLS") == 1, MSTA_MINUS_LS),
        )
        for on, bit in flags:
            if on:
                bits |= bit
        return bits

    async def _post(self, field: str, value: Any, force: bool = False) -> None:
        """Write ``field`` (its monitors fire) only when its value changed."""
        if force or self._posted.get(field) != value:
            self._posted[field] = value
            await self.fields[field].write(value, verify_value=False)


def _refuse_put(pvname: str, field: str) -> Any:
    async def refuse(instance: Any, value: Any) -> Any:
        raise ValueError(
            f"{pvname}.{field} follows the workspace and the controller; it is not set here"
        )

    return refuse
