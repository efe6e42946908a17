"""The IOC's stage: three motor records and the PVs beside them, over one ``StageLink``.

The IOC is one named client of the stage process (``source`` ``epics:PREFIX``), through the
same table of operations and the same control rules as the web process: its moves, halts
and refusals reach the event log under that name, and it takes control as any operator
does (its first move while nobody holds control), or is refused while another holds it.

Two rates. Every ``POLL_S`` the latest streamed snapshot drives what must not lag (DMOV,
MOVN, SPMG, the flags, a move's end and its readback); at ``hz`` the continuous values
(RBV, the poses, the limits) are posted. Readbacks are the controller's filtered pose
estimate, read from the recorder with one call, so a record's RBV at DMOV 1 is what its
on-target decision saw.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

from server.common.errors import LimitError, NotConnectedError, StageError
from server.common.snapshot import StateSnapshot
from server.epics.limits import axis_reach, axis_speed, pzt_speed
from server.epics.motor import AxisRecord, AxisView, Refused
from server.epics.stage_pvs import StagePvs
from server.wire import ops
from server.wire.link import StageLink
from sim.scan.limits import ScanLimits
from sim.types import Pose

log = logging.getLogger(__name__)

POLL_S = 0.01  # the stream arrives at 100 Hz
_POSE_FIELDS = ("x_um", "y_um", "gamma_urad")
_ESTIMATE = [f"estimate_{f}" for f in _POSE_FIELDS]
_REFUSALS = (StageError, ValueError)
_SLEW_UM_S = ScanLimits().slew_limit_um_s  # the amplifiers' current-limited slew


class StageIoc:
    """The PV database of ``prefix`` and the task that keeps it current."""

    def __init__(self, prefix: str, link: StageLink, hz: float) -> None:
        if not (math.isfinite(hz) and hz > 0):
            raise ValueError(f"hz must be finite and > 0, got {hz!r}")
        self.prefix = prefix
        self.source = f"epics:{prefix}"
        self._link = link
        self._slow_every = max(1, round(1.0 / (hz * POLL_S)))
        self.axes = [AxisRecord(prefix, k, self) for k in range(3)]
        self.pvs = StagePvs(prefix, {
            "LOOP": self._put_loop, "HALT": self._put_halt, "RESET": self._put_reset,
            "CLAIM": self._put_claim, "RELEASE": self._put_release,
        })  # fmt: skip
        self._moving = asyncio.Lock()
        self._commanded: Pose | None = None  # the last pose this IOC had admitted
        self._commanded_id = 0
        self._parameters: dict[str, Any] = {}
        self._events_seen = 0
        self._was_up = False

    @property
    def pvdb(self) -> dict[str, Any]:
        db = {a.pvname: a.pv for a in self.axes}
        db.update(self.pvs.pvdb)
        return db

    # --- requests from the records and the PVs -----------------------------------------

    async def move_axis(self, axis: int, value: float) -> int | Refused:
        """Move ``axis`` to ``value``, the others held where they are commanded."""
        return await self._move(axis, lambda base: value)

    async def jog_axis(self, axis: int, step: float) -> int | Refused:
        """Move ``axis`` by ``step`` from where it is commanded (jogs back to back add up)."""
        return await self._move(axis, lambda base: base + step)

    async def _move(self, axis: int, target: Callable[[float], float]) -> int | Refused:
        # An absolute move from the setpoint this IOC knows (the latest snapshot's, or its
        # own last admitted move, not yet in a snapshot): two puts at once, serialised by
        # the lock, must not undo each other's axis.
        async with self._moving:
            try:
                snap = self._link.snapshot()
            except NotConnectedError as exc:
                return await self._refused(exc, None)
            base = snap.setpoint
            if self._commanded is not None and self._commanded_id > snap.move_id:
                base = self._commanded
            pose = base._replace(**{_POSE_FIELDS[axis]: target(base[axis])})
            try:
                move_id = await self._link.call(ops.MOVE, ops.MoveArgs(pose, self.source))
            except _REFUSALS as exc:
                return await self._refused(exc, pose)
            self._commanded, self._commanded_id = pose, move_id
            return move_id

    async def halt(self) -> None:
        try:
            await self._link.halt(self.source)
        except NotConnectedError as exc:
            await self._refused(exc, None)
            raise

    async def stop(self) -> None:
        """A motor record's STOP: halt a moving stage, then clear the halt (when this IOC may:
        while another operator is in control the stage stays halted)."""
        try:
            moving = self._link.snapshot().moving
        except NotConnectedError:
            moving = False
        if not (moving or any(record.waiting for record in self.axes)):
            return
        await self.halt()
        with contextlib.suppress(*_REFUSALS):
            await self.reset()

    async def reset(self) -> None:
        await self._act(ops.RESET, ops.Source(self.source))

    async def set_speed(self, axis: int, speed_per_s: float) -> None:
        """The controller's PZT velocity limit that gives ``speed_per_s`` along ``axis``."""
        velocity = pzt_speed(self._link.kinematics, axis, speed_per_s)
        changes = {"velocity_um_per_s": velocity}
        await self._act(ops.CONTROLLER_SET, ops.ControllerSetArgs(changes, self.source))

    async def _put_loop(self, mode: str) -> None:
        await self._act(ops.SET_MODE, ops.ModeArgs("closed" if mode == "closed" else "open",
                                                   self.source))  # fmt: skip

    async def _put_halt(self, value: str) -> None:
        if value == "HALT":
            await self.halt()

    async def _put_reset(self, value: int) -> None:
        if value:
            await self.reset()

    async def _put_claim(self, value: int) -> None:
        if value:
            await self._act(ops.CLAIM_CONTROL, ops.ClaimArgs(self.source))
            await self._show_control()

    async def _put_release(self, value: int) -> None:
        if value:
            await self._act(ops.RELEASE_CONTROL, ops.Source(self.source))
            await self._show_control()

    async def _act(self, op: ops.Op[Any, Any], args: Any) -> Any:
        """``op``, its refusal shown in REFUSAL and raised again (the put fails with it)."""
        try:
            return await self._link.call(op, args)
        except _REFUSALS as exc:
            await self._refused(exc, None)
            raise

    async def _refused(self, exc: Exception, pose: Pose | None) -> Refused:
        reason = str(exc) or type(exc).__name__
        log.info("refused for %s: %s", self.source, reason)
        await self.pvs.post(self.pvs.refusal, reason)
        if pose is not None and not isinstance(exc, NotConnectedError):
            with contextlib.suppress(NotConnectedError):  # the event log names the IOC
                await self._link.call(ops.NOTE_REFUSAL, ops.RefusalArgs(self.source, reason, pose))
        return Refused(reason, isinstance(exc, LimitError))

    # --- the stage's state into the PVs ------------------------------------------------

    async def start(self) -> None:
        for record in self.axes:
            await record.start()

    async def run(self, stop: asyncio.Event) -> None:
        """Follow the stage until ``stop`` is set."""
        polls = 0
        while True:
            await asyncio.sleep(POLL_S)
            if stop.is_set():
                return
            try:
                snap = self._link.snapshot()
            except NotConnectedError as exc:
                await self._down(str(exc))
                continue
            slow = polls % self._slow_every == 0 or not self._was_up
            if not self._was_up:
                await self._came_up()
            polls += 1
            await self._follow(snap, slow)

    async def _follow(self, snap: StateSnapshot, slow: bool) -> None:
        views = self._views(snap, None)
        if slow or any(a.will_settle(v) for a, v in zip(self.axes, views, strict=True)):
            views = self._views(snap, await self._readback(snap))
        for record, view in zip(self.axes, views, strict=True):
            await record.follow(view, slow)
        await self.pvs.follow(snap, slow)
        if slow:
            await self._watch_events()

    def _views(self, snap: StateSnapshot, readback: Pose | None) -> list[AxisView]:
        kin, stroke = self._link.kinematics, self._link.info.stroke
        settled = snap.on_target or snap.halted or snap.fault is not None or not snap.connected
        rbv = readback if readback is not None else snap.setpoint
        p = self._parameters
        pzt_velocity = float(p.get("velocity_um_per_s", 0.0)) or _SLEW_UM_S
        accel_s = pzt_velocity / float(p.get("accel_um_per_s2", math.inf))
        views = []
        for k in range(3):
            views.append(AxisView(
                setpoint=snap.setpoint[k],
                readback=rbv[k],
                reach=axis_reach(kin, stroke, snap.setpoint, k),
                velocity=axis_speed(kin, k, pzt_velocity),
                max_velocity=axis_speed(kin, k, _SLEW_UM_S),
                accel_s=accel_s,
                deadband=float(p.get(f"tolerance_{_POSE_FIELDS[k]}", 0.0)),
                on_target=snap.on_target_axes[k],
                moving=snap.moving and not snap.on_target_axes[k],
                settled=settled,
                applied_id=snap.move_id,
                halted=snap.halted,
                closed_loop=snap.mode == "closed",
                has_probes=snap.measured is not None,
                problem=snap.fault is not None,
                connected=snap.connected,
            ))  # fmt: skip
        return views

    async def _readback(self, snap: StateSnapshot) -> Pose:
        """The controller's latest pose estimate; the probes' reading, or the gauges' pose
        through the kinematics, when the recorder has none."""
        try:
            window = await self._link.call(
                ops.RECORDER_WINDOW, ops.WindowArgs(snap.t_s - 0.005, None, _ESTIMATE)
            )
        except (NotConnectedError, ValueError):
            window = None
        if window is not None and len(window.rows):
            last = [float(v) for v in window.rows[-1]]
            if all(math.isfinite(v) for v in last):
                return Pose(*last)
        if snap.measured is not None:
            return snap.measured
        return self._link.kinematics.pose_of(snap.strain_um)

    async def _came_up(self) -> None:
        self._was_up = True
        log.info("stage process reached; following it")
        await self._load_parameters()
        await self._show_control()

    async def _down(self, why: str) -> None:
        if self._was_up:
            log.error("stage process lost: %s", why)
            self._was_up = False
        for record in self.axes:
            record.release(why)
        await self.pvs.down()

    async def _watch_events(self) -> None:
        """Control and the controller's parameters change by events; follow them."""
        kinds = set()
        for event in self._link.bus.since(self._events_seen):
            self._events_seen = event.seq
            kinds.add(event.kind)
        if "control" in kinds or "reset" in kinds:
            await self._show_control()
        if "controller" in kinds or "calibration" in kinds:
            await self._load_parameters()

    async def _load_parameters(self) -> None:
        try:
            self._parameters = await self._link.call(ops.CONTROLLER_GET, ops.NoArgs())
        except NotConnectedError as exc:
            log.warning("controller parameters not read: %s", exc)

    async def _show_control(self) -> None:
        try:
            holder = await self._link.call(ops.CONTROL_HOLDER, ops.NoArgs())
        except NotConnectedError:
            return
        await self.pvs.post(self.pvs.control, holder or "")
