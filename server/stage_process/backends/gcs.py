"""``gcs``: a PI GCS 2.0 piezo controller (E-727 class) over TCP, behind the Stage boundary.

The strain-gauge servo runs on the controller; this backend only carries targets and
readings. One tick is one transaction on the link: ``MOV`` (when the targets changed),
``POS?``, ``ONT?``, ``TSP?`` on the probe channels, ``VOL?``, every few ticks ``SVO?`` and
``OVF?`` (``server.gcs.watch``), and, only after a set command or an emergency stop,
``ERR?``, written back to back and answered in order: one round trip per tick.

``connect()`` learns the controller (``server.gcs.learn``: identity, axes, travel, servo
cycle, the commands and recorder options its firmware has, servo, AutoZero and slew-rate
states, the analog-input parameters), switches the servo on where it is off unless told
not to, and times the round trip of a tick to set ``info.max_rate_hz``. What is unsafe to
drive (an analog input commanding an axis or mixed into ``POS?``, probe channels without an
input) becomes ``info.refusal``: every tick then faults with it and sends nothing, until a
reset finds it cleared. ``ATZ`` (AutoZero) is never sent; ``ATZ?`` is reported.

The emergency stop (#24) goes out at once from any thread (it needs only the link's send
lock) and latches: no ``MOV`` is sent until ``rearm()``, the latch and the tick's write
ordered under that lock. A move's record by the controller rides on the ticks
(``server.gcs.recording``, ``server.gcs.records``); the servo can be switched per axis
(``set_servo``); a scan runs on the wave generator (``wave_run``, ``server.gcs.wave``).
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from server.common.errors import DeviceError, FaultError, NotConnectedError, StageError
from server.common.stage_info import ControllerRecord, StageInfo
from server.gcs import (
    Connection,
    Controller,
    ControllerError,
    GCSError,
    learn,
    parse_address,
    recording,
)
from server.gcs import controller as q
from server.gcs.describe import describe
from server.gcs.errors import error_text
from server.gcs.records import RecordDesk, plan_records
from server.gcs.tick import RATES_HZ, TickReader, move_line, sustainable_rate_hz
from server.gcs.watch import FROZEN_TICKS, WATCH_HZ, Watch
from server.gcs.wave import WaveFacts, WaveRun, learn_wave
from server.stage_process.backends import Readings, ServoStage
from server.stage_process.backends.registry import BackendOptions
from sim.types import Actuators
from sim.workspace import DEFAULT_STROKE

if TYPE_CHECKING:
    from server.common.settings import Settings

__all__ = ["RATES_HZ", "GCSStage", "Options", "ServoStage", "create", "sustainable_rate_hz"]
log = logging.getLogger(__name__)

ERR_LINE = b"ERR?\n"
STOPPED = 10  # the error #24 and STP leave: expected after our own stop
PROVISIONAL_RATE_HZ = 1000.0  # until connect() has measured the link
PROBES_FOR_RATE = 50  # tick transactions timed at connect
WARM_UP_TICKS = 10  # and the ones before them, not timed

NAME = "gcs"
HELP = "a PI GCS 2.0 piezo controller (E-727 class) over TCP, or `microstage emulate`"


class Options(BackendOptions):
    """Where the controller is, which of its inputs are the probes, how long to wait."""

    model_config = SettingsConfigDict(env_prefix="MICROSTAGE_GCS_", frozen=True, extra="forbid")

    address: str = Field(description="HOST:PORT of the controller (port 50000 on PI's E-7xx)")
    probe_channels: tuple[int, int, int] = Field(
        (4, 5, 6), description="controller input channels of eddy-current probes 1-3"
    )
    timeout_s: float = Field(2.0, gt=0, le=30, description="how long an answer may take, s")
    servo_on_connect: bool = Field(
        True, description="switch the servo on at connect where it is off (false: leave it)"
    )

    @field_validator("address")
    @classmethod
    def _host_and_port(cls, address: str) -> str:
        parse_address(address)  # ValueError names what is wrong with it
        return address


def create(settings: Settings, options: Options) -> GCSStage:
    """The GCS stage the options describe; no I/O (``connect`` opens the link)."""
    host, port = parse_address(options.address)
    channels = tuple(str(c) for c in options.probe_channels)
    return GCSStage(
        host, port, channels, timeout_s=options.timeout_s, servo_on_connect=options.servo_on_connect
    )


def _triple(values: Mapping[str, float], keys: tuple[str, ...]) -> tuple[float, float, float]:
    return (values[keys[0]], values[keys[1]], values[keys[2]])


class GCSStage:
    """A GCS 2.0 controller as a Stage backend (also a ``RecordingStage``); see above."""

    def __init__(
        self,
        host: str,
        port: int = 50000,
        probe_channels: tuple[str, ...] = ("4", "5", "6"),
        timeout_s: float = 2.0,
        frozen_ticks: int = FROZEN_TICKS,
        record_settings: recording.Settings | None = None,
        servo_on_connect: bool = True,
    ) -> None:
        if len(probe_channels) != 3:
            raise ValueError(f"need three probe channels, got {probe_channels}")
        self.link = Connection(host, port, timeout_s)
        self.device = Controller(self.link)
        self.probe_channels = probe_channels
        self.servo_on_connect = servo_on_connect
        self.axes: tuple[str, str, str] = ("1", "2", "3")
        self.info = StageInfo(
            kind="gcs",
            stroke=DEFAULT_STROKE,
            servo_rate_hz=0.0,  # not known until connect()
            max_rate_hz=PROVISIONAL_RATE_HZ,
            probe_channels=tuple(f"TSP {c}" for c in probe_channels),
            has_truth=False,
            description=f"PI GCS 2.0 controller at {host}:{port} (not connected yet)",
        )
        self.facts: learn.Facts | None = None
        self.round_trip_s: tuple[float, float] = (math.nan, math.nan)  # median, p90
        self.connect_s = math.nan  # the last connect(), link to first readings
        self.watch = Watch(self.axes, probe_channels, frozen_ticks=frozen_ticks)
        self._identity: list[str] = []
        self._stopped = False
        self._stop_error_due = False  # #24 left error 10: read it with the next tick
        self._last_sent: tuple[float, float, float] | None = None
        self._t0 = time.monotonic()
        self.record_settings = record_settings or recording.Settings()
        self.records = RecordDesk(self.record_settings)
        self._make_queries(probes=True)

    # ----- the Stage protocol -----
    def connect(self) -> Readings:
        """Open the link, learn the controller, time its round trip; the first readings."""
        self.records.fail_all("the link to the controller was re-established: record lost")
        t0 = time.perf_counter()
        try:
            self.link.connect()
            readings = self._learn()
        except (GCSError, StageError) as exc:
            self.link.close()
            raise NotConnectedError(
                f"controller at {self.link.host}:{self.link.port}: {exc}"
            ) from exc
        self.connect_s = time.perf_counter() - t0
        self.info.learned["connect_s"] = self.connect_s
        return readings

    def close(self) -> None:
        """Close the link; the controller keeps holding its targets."""
        self.link.close()

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        """One transaction: [recorder arm,] MOV when the targets changed, the readings
        (µm, V), [SVO?/OVF?,] [ERR?,] [a chunk of the controller's record]. ``dt_s`` is
        not used: the controller runs on its own clock."""
        if self.info.refusal:
            raise FaultError(f"the console refuses to drive this controller: {self.info.refusal}")
        return self._tick(targets_um)

    def held_targets(self) -> Actuators:
        """``MOV?``: the targets the controller holds now."""
        try:
            t = _triple(self.device.ask(q.targets(self.axes)), self.axes)
        except GCSError as exc:
            raise self._lost(exc) from exc
        return Actuators(*t)

    def emergency_stop(self) -> None:
        """#24 on the link now, from any thread; latches until ``rearm``. A controller the
        console refuses to drive is sent nothing."""

        def latch() -> None:
            self._stopped = True
            self._stop_error_due = not self.info.refusal

        if self.info.refusal:
            latch()
            return
        try:
            self.link.stop_all(before=latch)
        except GCSError as exc:  # no link: nothing can move it from here either
            latch()
            log.warning("emergency stop not sent, the link is down: %s", exc)

    def rearm(self) -> None:
        """Accept targets again; the next tick re-sends them even if unchanged. The
        controller is learnt again first: a refusal the operator cleared lifts, and the
        servo state found becomes the one expected."""
        self._stopped = False
        self._last_sent = None
        if self.link.connected:
            try:
                self._relearn()
            except GCSError as exc:
                raise self._lost(exc) from exc

    # ----- the servo per axis (any thread; call while the loop is halted) -----
    def servo_state(self) -> tuple[bool, bool, bool]:
        """Servo on per axis, as last read (at connect and every watch tick)."""
        on = self.watch.servo_on
        return (on[self.axes[0]], on[self.axes[1]], on[self.axes[2]])

    def set_servo(self, servo_on: Mapping[int, bool]) -> None:
        """``SVO``: the servo of actuators (index 0-2) on or off, as the operator's action
        (so the watch does not call it a drop). The controller holds where an axis is when
        its loop closes; the loop's reset then takes its position from ``held_targets``."""
        if self.info.refusal:
            raise FaultError(f"the console refuses to drive this controller: {self.info.refusal}")
        if any(i not in (0, 1, 2) for i in servo_on):
            raise ValueError(f"actuators are 0, 1 and 2, got {sorted(servo_on)}")
        wanted = {self.axes[i]: bool(v) for i, v in servo_on.items()}
        before = self.watch.expected()
        self.watch.expect({a: False for a, v in wanted.items() if not v})  # before: no drop
        try:
            self.device.set_servo(wanted)
        except ControllerError as exc:
            self.watch.expect(before)
            raise DeviceError(exc.code, exc.text, exc.command) from exc
        except GCSError as exc:
            raise self._lost(exc) from exc
        self.watch.expect(wanted)
        self._last_sent = None
        log.warning("servo switched by the operator: %s", wanted)

    # ----- the controller's own recorder (RecordingStage), from any thread -----
    def arm_record(self) -> int:
        """Ask for the next move's record (see ``RecordingStage``)."""
        return self.records.arm(self.info.max_rate_hz)

    def bind_record(
        self, ticket: int, move_id: int, targets_um: tuple[float, float, float] | None = None
    ) -> None:
        self.records.bind(ticket, move_id, targets_um)

    def cancel_record(self, ticket: int) -> None:
        self.records.cancel(ticket)

    def controller_record(self, move_id: int) -> ControllerRecord | None:
        return self.records.view(move_id)

    # ----- the wave generator (WaveStage), from a scan's thread while the loop is passive -----
    def wave_facts(self) -> WaveFacts:
        return learn_wave(self.link, learn.SENTINEL, self._identity)

    def wave_run(self, rate_cycles: int) -> WaveRun:
        if self.info.refusal:
            raise FaultError(f"the console refuses to drive this controller: {self.info.refusal}")
        return WaveRun(self.link, self.axes, self.info.servo_rate_hz, rate_cycles,
                       lambda: self._stopped, lambda: time.monotonic() - self._t0)  # fmt: skip

    # ----- connect -----
    def _learn(self) -> Readings:
        d = self.device
        self._identity = self.link.query(b"*IDN?\n")
        stale, sai = self.link.transact([ERR_LINE, b"SAI?\n"], 2)
        if stale and stale[0].strip() not in ("0", ""):
            log.info("controller had error %s stored at connect (cleared)", stale[0])
        axes = tuple(a.strip() for a in sai if a.strip())
        if len(axes) < 3:
            raise NotConnectedError(f"controller has axes {axes}; three are needed")
        self.axes = (axes[0], axes[1], axes[2])
        facts = learn.learn(self.link, self._identity, self.axes, self.probe_channels)
        switched = self._servo_at_connect(facts)
        self._stop_error_due = False  # the stale error was just read; a latched stop stays
        self.watch = Watch(
            self.axes, self.probe_channels, facts.overflow is not None, self.watch.frozen_ticks
        )
        self.watch.expect({**facts.servo_on, **dict.fromkeys(switched, True)})
        self.records.plan = plan_records(facts, self.axes, self.record_settings)
        self._make_queries(probes=not facts.missing_probe_channels)
        self._last_sent = _triple(d.ask(q.targets(self.axes)), self.axes)
        self._t0 = time.monotonic()
        readings = self._time_round_trips()
        rate_hz = sustainable_rate_hz(self.round_trip_s[1], 1.0 / facts.servo_cycle_s)
        self.watch.every = max(1, round(rate_hz / WATCH_HZ))
        self.facts = facts
        self.info = self._info(facts, switched)
        for item in facts.degraded:
            log.info("controller lacks %s: %s", item.feature, item.reason)
        for note in facts.notes:
            log.warning("controller: %s", note)
        if self.info.refusal:
            log.error("refusing to drive the controller: %s", self.info.refusal)
        log.info("connected: %s (%s)", self.info.identity, self.info.description)
        return readings

    def _servo_at_connect(self, facts: learn.Facts) -> list[str]:
        off = [a for a in self.axes if not facts.servo_on[a]]
        if not off or facts.unsafe:
            return []
        if not self.servo_on_connect:
            log.warning("servo off on axes %s, left off (servo_on_connect is false)", off)
            return []
        log.warning("servo was off on axes %s: switching it on (it holds where it is)", off)
        self.device.set_servo(dict.fromkeys(off, True))
        return off

    def _relearn(self) -> None:
        stale = self.device.error()  # our own #24's error 10, most likely: read it first
        if stale and not (stale == STOPPED and self._stop_error_due):
            log.info("controller had error %d stored at the reset (cleared)", stale)
        self._stop_error_due = False
        facts = learn.learn(self.link, self._identity, self.axes, self.probe_channels)
        lifted = bool(self.info.refusal) and not facts.unsafe  # as if connecting now
        switched = self._servo_at_connect(facts) if lifted else []
        self.facts = facts
        self.watch.expect({**facts.servo_on, **dict.fromkeys(switched, True)})
        self._make_queries(probes=not facts.missing_probe_channels)
        self.info = self._info(facts, switched)
        if self.info.refusal:
            log.error("still refusing to drive the controller: %s", self.info.refusal)

    def _info(self, facts: learn.Facts, switched: list[str]) -> StageInfo:
        where = (self.link.host, self.link.port, self.probe_channels)
        return describe(
            facts,
            self.records.plan,
            where,
            self.round_trip_s,
            switched,
            watch_every=self.watch.every,
            connect_s=self.connect_s,
        )

    def _time_round_trips(self) -> Readings:
        """Time read-only ticks (after a few unmeasured ones that warm both ends up)."""
        times = []
        readings = self._tick(None)
        for i in range(WARM_UP_TICKS + PROBES_FOR_RATE):
            t = time.perf_counter()
            readings = self._tick(None)
            if i >= WARM_UP_TICKS:
                times.append(time.perf_counter() - t)
        times.sort()
        self.round_trip_s = (statistics.median(times), times[int(0.9 * (len(times) - 1))])
        return readings

    # ----- one tick -----
    def _tick(self, targets_um: Actuators | None) -> Readings:
        move = None if targets_um is None else move_line(self.axes, targets_um, self._last_sent)
        rec = self.records.current()
        sent: list[bytes] = []
        layout = [0, 0, 0, 0]  # answers of: the arm, the watch, ERR?, the record's reads
        now_s = time.monotonic() - self._t0

        def build() -> tuple[list[bytes], int]:
            # Runs under the link's send lock: the stop latch cannot change in between.
            if move is not None and not self._stopped:
                sent.append(move[0])
            arm = rec.arm_lines(bool(sent)) if rec is not None else []
            watch = self.watch.lines()
            check = bool(sent) or self._stop_error_due
            tail = rec.read_lines(now_s) if rec is not None else []
            lines = [*arm, *sent, *self._read_lines, *watch, *([ERR_LINE] if check else []), *tail]
            layout[:] = [
                rec.n_arm_answers if rec is not None else 0,
                self.watch.n_answers,
                int(check),
                rec.n_read_answers if rec is not None else 0,
            ]
            return lines, sum(layout) + len(self._read_lines)

        t_send = time.monotonic()
        try:
            answers = self._transact(build)
        except StageError as exc:
            if rec is not None:
                rec.fail(f"the tick carrying the record failed: {exc}")
            raise
        t_recv = time.monotonic()
        n_arm, n_watch, n_err, n_tail = layout
        if rec is not None and n_arm:
            self._took_arm(rec, answers[0], t_send, t_recv)
        k = n_arm + len(self._read_lines)
        readings = self._parse(answers[n_arm:k])
        code = self._parse_err(answers[k + n_watch]) if n_err else 0
        if sent and move is not None:
            self._last_sent = move[1]
        if rec is not None:
            rec.took_readings(readings.t_s, all(readings.on_target), self._last_sent)
            if n_tail:
                rec.took_reads(answers[len(answers) - n_tail :], readings.t_s, t_recv - t_send)
        try:
            return self._judge(readings, code, sent, answers[k : k + n_watch])
        except DeviceError as exc:
            if rec is not None and n_arm:
                rec.fail(f"the move's command was refused: {exc}")
            raise

    def _took_arm(
        self, rec: recording.Recording, answer: list[str], t_send: float, t_recv: float
    ) -> None:
        try:
            consumed = rec.took_arm(
                [answer], t_send - self._t0, t_recv - self._t0, self._stop_error_due
            )
        except GCSError as exc:
            raise self._lost(exc) from exc
        if consumed:  # the arm's ERR? read the error 10 of our own #24
            self._stop_error_due = False
            log.info("controller confirms the stop (error 10 after our #24)")

    def _make_queries(self, probes: bool) -> None:
        self._reader = TickReader(self.axes, self.probe_channels, probes)
        self._read_lines = self._reader.lines

    def _transact(self, build: Callable[[], tuple[list[bytes], int]]) -> list[list[str]]:
        if not self.link.connected:
            raise NotConnectedError("not connected to the controller")
        try:
            return self.link.transact_built(build)
        except ControllerError as exc:  # a query went unanswered and ERR? said why
            raise DeviceError(exc.code, exc.text, exc.command) from exc
        except GCSError as exc:
            raise self._lost(exc) from exc

    def _parse(self, answers: list[list[str]]) -> Readings:
        """Typed values of the tick's readings (µm, V); no probes where there are none."""
        try:
            strain, volts, probes, on_target = self._reader.parse(answers)
        except GCSError as exc:
            raise self._lost(exc) from exc
        except ValueError as exc:  # a non-finite POS? or VOL?
            raise FaultError(str(exc)) from exc
        t_s = time.monotonic() - self._t0
        return Readings(t_s, strain, volts, probes, on_target, self.servo_state())

    def _parse_err(self, answer: list[str]) -> int:
        try:
            return q.error_query().parse(answer)
        except GCSError as exc:
            raise self._lost(exc) from exc

    def _judge(
        self, readings: Readings, code: int, sets: list[bytes], watched: list[list[str]]
    ) -> Readings:
        try:
            fault = self.watch.took(watched)
        except GCSError as exc:
            raise self._lost(exc) from exc
        if readings.probe_um is not None:
            fault = fault or self.watch.probe_fault(readings.probe_um)
        if fault:
            raise FaultError(fault)
        if not code:
            return readings
        if code == STOPPED and self._stop_error_due:  # our own #24: success, as GCS drivers do
            self._stop_error_due = False
            log.info("controller confirms the stop (error 10 after our #24)")
            return readings
        command = sets[0].decode("cp1252").strip() if sets else "ERR?"
        self._last_sent = None  # the controller refused: it holds what it held
        raise DeviceError(code, error_text(code), command)

    def _lost(self, exc: Exception) -> NotConnectedError:
        self.link.close()
        return NotConnectedError(f"link to the controller lost: {exc}")
