"""``gcs``: a PI GCS 2.0 piezo controller (E-727 class) over TCP, behind the Stage boundary.

The strain-gauge servo runs on the controller; this backend only carries targets and
readings. One tick is one transaction on the link: ``MOV`` (when the targets changed),
``POS?``, ``ONT?``, ``TSP?`` on the probe channels, ``VOL?`` and, only after a set command
or an emergency stop, ``ERR?``, written back to back and answered in order, so a tick
costs one round trip however many lines it carries. ``connect()`` reads the stroke from
``TMN?``/``TMX?``, the servo cycle from ``SPA?`` and measures the round trip of a tick to
set ``info.max_rate_hz``; until then ``info`` is provisional.

The emergency stop (#24) goes out on the link at once from any thread: it needs only the
link's send lock, which a thread blocked on an answer does not hold. It latches: no ``MOV``
is sent until ``rearm()``, and the latch and the tick's write are ordered under that lock,
so a target computed before the stop can never reach the controller after it.

A move may ask for the controller's own record of it (``RecordingStage``): requests from
other threads wait in a queue that ``exchange`` reads. The recorder is armed by lines put
before the move's ``MOV`` in its tick, and read back by one bounded ``DRR?`` chunk (and a
``DRL?``) after each later tick's queries, in the same single transaction
(``server.gcs.recording``).
"""

from __future__ import annotations

import logging
import math
import queue
import statistics
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from server.gcs import (
    AnswerTimeoutError,
    Connection,
    Controller,
    ControllerError,
    GCSError,
    parse_address,
    recording,
)
from server.gcs import controller as q
from server.gcs.errors import error_text
from server.gcs.framing import encode_command, parse_int
from server.stages import (
    ControllerRecord,
    DeviceError,
    FaultError,
    NotConnectedError,
    Readings,
    StageError,
    StageInfo,
)
from sim.plant import DEFAULT_STROKE
from sim.types import Actuators
from sim.workspace import StrokeRange

if TYPE_CHECKING:
    from server.settings import Settings

log = logging.getLogger(__name__)

ERR_LINE = b"ERR?\n"
STOPPED = 10  # the error #24 and STP leave: expected after our own stop
PROVISIONAL_RATE_HZ = 1000.0  # until connect() has measured the link
RATE_MARGIN = 1.5  # the loop gets this much headroom over the measured round trip (p90)
RATES_HZ = (2000.0, 1000.0, 500.0, 250.0, 200.0, 100.0, 50.0, 20.0, 10.0)
PROBES_FOR_RATE = 50  # tick transactions timed at connect
WARM_UP_TICKS = 10  # and the ones before them, not timed
FROZEN_TICKS = 500  # identical probe readings in a row that mean a frozen input
RECORDS_KEPT = 8  # finished controller records kept for their trace
CHUNK_BUDGET = 0.75  # of the loop's period: the most a tick carrying a record chunk may take
_SAME_UM = 1e-9


def create(settings: Settings) -> GCSStage:
    """The backend for ``--stage gcs``: ``gcs_address``, probe channels and timeout; no I/O."""
    if not settings.gcs_address:
        raise ValueError("the gcs stage needs --gcs-address HOST:PORT (MICROSTAGE_GCS_ADDRESS)")
    host, port = parse_address(settings.gcs_address)
    channels = tuple(str(c) for c in settings.gcs_probe_channels)
    return GCSStage(host, port, channels, timeout_s=settings.gcs_timeout_s)


def sustainable_rate_hz(p90_s: float, servo_rate_hz: float) -> float:
    """The loop rate a tick round trip of ``p90_s`` sustains with margin, rounded down to
    one of ``RATES_HZ`` (whole servo cycles per tick, and a rate the controller's gains
    were tuned for rather than whatever the link measured that second); a link slower
    than the slowest of them gets its own rate."""
    limit_hz = min(servo_rate_hz, 1.0 / (RATE_MARGIN * p90_s))
    return next((r for r in RATES_HZ if r <= limit_hz), limit_hz)


def _triple(values: dict[str, float], keys: tuple[str, ...]) -> tuple[float, float, float]:
    return (values[keys[0]], values[keys[1]], values[keys[2]])


class GCSStage:
    """A GCS 2.0 controller as a Stage backend; see the module docstring."""

    def __init__(
        self,
        host: str,
        port: int = 50000,
        probe_channels: tuple[str, ...] = ("4", "5", "6"),
        timeout_s: float = 2.0,
        frozen_ticks: int = FROZEN_TICKS,
        record_settings: recording.Settings | None = None,
    ) -> None:
        if len(probe_channels) != 3:
            raise ValueError(f"need three probe channels, got {probe_channels}")
        self.link = Connection(host, port, timeout_s)
        self.device = Controller(self.link)
        self.probe_channels = probe_channels
        self.frozen_ticks = frozen_ticks
        self.axes: tuple[str, str, str] = ("1", "2", "3")
        self.info = StageInfo(
            kind="gcs",
            stroke=DEFAULT_STROKE,
            servo_rate_hz=0.0,  # not known until connect()
            max_rate_hz=PROVISIONAL_RATE_HZ,
            probe_channels=tuple(f"TSP {c}" for c in probe_channels),
            has_truth=False,
            identity="",
            description=f"PI GCS 2.0 controller at {host}:{port} (not connected yet)",
        )
        self.round_trip_s: tuple[float, float] = (math.nan, math.nan)  # median, p90
        self._stopped = False
        self._stop_error_due = False  # #24 left error 10: read it with the next tick
        self._servo_on = (True, True, True)
        self._last_sent: tuple[float, float, float] | None = None
        self._t0 = time.monotonic()
        self._same = [0, 0, 0]
        self._last_probe: tuple[float, float, float] | None = None
        self._make_queries()
        # The controller's own recorder (RecordingStage): tables learnt at connect.
        self.record_settings = record_settings or recording.Settings()
        self._tables: tuple[recording.Table, ...] = ()
        self._record_requests: queue.SimpleQueue[recording.Recording] = queue.SimpleQueue()
        self._records_lock = threading.Lock()
        self._records: dict[int, recording.Recording] = {}  # by ticket, oldest first
        self._record: recording.Recording | None = None  # the loop thread's, being taken

    # ----- the Stage protocol -----
    def connect(self) -> Readings:
        """Open the link, learn the controller, time its round trip; the first readings."""
        self._fail_records("the link to the controller was re-established: record lost")
        try:
            self.link.connect()
            return self._learn()
        except (GCSError, StageError) as exc:
            self.link.close()
            raise NotConnectedError(
                f"controller at {self.link.host}:{self.link.port}: {exc}"
            ) from exc

    def close(self) -> None:
        """Close the link; the controller keeps holding its targets."""
        self.link.close()

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        """One transaction: [recorder arm,] MOV when the targets changed, the readings
        (µm, V), [ERR?,] [a chunk of the controller's record]."""
        move = None if targets_um is None else self._move_line(targets_um)
        rec = self._current_record()
        sent: list[bytes] = []
        layout = [0, 0, 0]  # answers of: the arm, ERR?, the record's reads
        now_s = time.monotonic() - self._t0

        def build() -> tuple[list[bytes], int]:
            # Runs under the link's send lock: the stop latch cannot change in between.
            if move is not None and not self._stopped:
                sent.append(move[0])
            arm = rec.arm_lines(bool(sent)) if rec is not None else []
            tail = rec.read_lines(now_s) if rec is not None else []
            check = bool(sent) or self._stop_error_due
            lines = [*arm, *sent, *self._read_lines, *([ERR_LINE] if check else []), *tail]
            if rec is not None:
                layout[:] = [rec.n_arm_answers, int(check), rec.n_read_answers]
            else:
                layout[:] = [0, int(check), 0]
            return lines, sum(layout) + len(self._read_lines)

        t_send = time.monotonic()
        try:
            answers = self._transact(build)
        except StageError as exc:
            if rec is not None:
                rec.fail(f"the tick carrying the record failed: {exc}")
            raise
        t_recv = time.monotonic()
        n_arm, n_err, n_tail = layout
        if rec is not None and n_arm:
            try:
                consumed = rec.took_arm(answers[:1], t_send - self._t0, t_recv - self._t0,
                                        self._stop_error_due)  # fmt: skip
            except GCSError as exc:
                raise self._lost(exc) from exc
            if consumed:  # the arm's ERR? read the error 10 of our own #24
                self._stop_error_due = False
                log.info("controller confirms the stop (error 10 after our #24)")
        reads = answers[n_arm : n_arm + len(self._read_lines) + n_err]
        readings, code = self._parse(reads)
        if sent and move is not None:
            self._last_sent = move[1]
        if rec is not None:
            rec.took_readings(readings.t_s, all(readings.on_target), self._last_sent)
            if n_tail:
                rec.took_reads(answers[len(answers) - n_tail :], readings.t_s, t_recv - t_send)
        try:
            return self._judge(readings, code, sent)
        except DeviceError as exc:
            if rec is not None and n_arm:
                rec.fail(f"the move's command was refused: {exc}")
            raise

    def held_targets(self) -> Actuators:
        """``MOV?``: the targets the controller holds now."""
        try:
            t = _triple(self.device.ask(q.targets(self.axes)), self.axes)
        except GCSError as exc:
            raise self._lost(exc) from exc
        return Actuators(*t)

    def emergency_stop(self) -> None:
        """#24 on the link now, from any thread; latches until ``rearm``."""

        def latch() -> None:
            self._stopped = True
            self._stop_error_due = True

        try:
            self.link.stop_all(before=latch)
        except GCSError as exc:  # no link: nothing can move it from here either
            latch()
            log.warning("emergency stop not sent, the link is down: %s", exc)

    def rearm(self) -> None:
        """Accept targets again; the next tick re-sends them even if unchanged."""
        self._stopped = False
        self._last_sent = None

    # ----- the controller's own recorder (RecordingStage), from any thread -----
    def arm_record(self) -> int:
        """Ask for the next move's record (see ``server.stages.RecordingStage``)."""
        if not self._tables:
            raise FaultError(
                "this controller offers no data recorder the console can read "
                "(TNR?/DRL? unanswered at connect, or not connected yet)"
            )
        rec = recording.Recording(
            self._tables,
            self.info.servo_rate_hz,
            self.record_settings,
            tick_budget_s=CHUNK_BUDGET / self.info.max_rate_hz,
        )
        with self._records_lock:
            busy = next((r for r in self._records.values() if r.busy), None)
            if busy is not None:
                raise FaultError(
                    f"the controller's recorder is busy with move {busy.move_id}'s record "
                    f"({busy.state}, {busy.read} of {busy.points or '?'} points read): "
                    "ask again once it is complete"
                )
            self._records[rec.ticket] = rec
            for old in list(self._records)[:-RECORDS_KEPT]:
                del self._records[old]
        self._record_requests.put(rec)
        return rec.ticket

    def bind_record(
        self, ticket: int, move_id: int, targets_um: tuple[float, float, float] | None = None
    ) -> None:
        with self._records_lock:
            rec = self._records[ticket]
            rec.targets_um = targets_um
            rec.move_id = move_id  # last: the loop thread reads it without the lock

    def cancel_record(self, ticket: int) -> None:
        with self._records_lock:
            rec = self._records.pop(ticket, None)
        if rec is not None:
            rec.cancel()

    def controller_record(self, move_id: int) -> ControllerRecord | None:
        with self._records_lock:
            rec = next((r for r in self._records.values() if r.move_id == move_id), None)
        if rec is None:
            return None
        state, rate_hz, t0_s, t0_unc_s, sources, values, points, error = rec.view()
        return ControllerRecord(
            state=state,  # type: ignore[arg-type]
            rate_hz=rate_hz,
            t0_s=t0_s,
            t0_uncertainty_s=t0_unc_s,
            names=tuple(t.name for t in rec.tables),
            sources=sources,
            values=values,
            points=points,
            error=error,
        )

    def _current_record(self) -> recording.Recording | None:
        """The record the loop thread is taking, or the next one asked for."""
        rec = self._record
        while rec is None or not rec.busy:
            try:
                rec = self._record_requests.get_nowait()
            except queue.Empty:
                rec = None
                break
        self._record = rec
        return rec

    def _fail_records(self, why: str) -> None:
        with self._records_lock:
            for rec in self._records.values():
                rec.fail(why)

    def _recorder_tables(self) -> tuple[recording.Table, ...]:
        """The tables to record, if the controller has a recorder that ``DRL?`` counts."""
        try:
            n_tables = parse_int(self.link.query(b"TNR?\n")[0], "TNR?")
            self.link.query(encode_command("DRL?", [1]))
        except (ControllerError, AnswerTimeoutError) as exc:
            log.info("no usable data recorder (%s): moves get no controller record", exc)
            return ()
        return recording.plan_tables(self.axes, n_tables)

    # ----- connect -----
    def _learn(self) -> Readings:
        d = self.device
        identity = d.identify()
        axes = d.axes()
        if len(axes) < 3:
            raise NotConnectedError(f"controller has axes {axes}; three are needed")
        self.axes = (axes[0], axes[1], axes[2])
        stale = d.error()
        if stale:
            log.info("controller had error %d stored at connect (cleared)", stale)
        stroke = self._stroke()
        servo = d.ask(q.servo_state(self.axes))
        off = {a: True for a in self.axes if not servo[a]}
        if off:  # closing the loop holds where the axis is: it does not move
            log.warning("servo was off on axes %s: switching it on", sorted(off))
            d.set_servo(off)
        self._servo_on = (True, True, True)
        servo_rate_hz = 1.0 / d.servo_cycle_s(self.axes[0])
        self._tables = self._recorder_tables()
        self._stop_error_due = False  # the stale error was just read; a latched stop stays
        self._make_queries()
        self._last_sent = _triple(d.ask(q.targets(self.axes)), self.axes)
        self._t0 = time.monotonic()
        self._same = [0, 0, 0]
        self._last_probe = None
        readings = self._time_round_trips()
        self.info = self._info(identity, stroke, servo_rate_hz)
        log.info("connected: %s (%s)", identity, self.info.description)
        return readings

    def _info(self, identity: str, stroke: StrokeRange, servo_rate_hz: float) -> StageInfo:
        median, p90 = self.round_trip_s
        return StageInfo(
            kind="gcs",
            stroke=stroke,
            servo_rate_hz=servo_rate_hz,
            max_rate_hz=sustainable_rate_hz(p90, servo_rate_hz),
            probe_channels=self.info.probe_channels,
            has_truth=False,
            identity=identity,
            controller_record_hz=(
                servo_rate_hz / self.record_settings.rate_cycles if self._tables else 0.0
            ),
            description=(
                f"PI GCS 2.0 controller at {self.link.host}:{self.link.port}, axes "
                f"{','.join(self.axes)}, probes on {','.join(self.probe_channels)}; "
                f"tick round trip {median * 1e3:.2f} ms median, {p90 * 1e3:.2f} ms p90"
            ),
        )

    def _stroke(self) -> StrokeRange:
        lo = self.device.ask(q.travel_min(self.axes))
        hi = self.device.ask(q.travel_max(self.axes))
        lo_um, hi_um = max(lo.values()), min(hi.values())
        if len(set(lo.values())) > 1 or len(set(hi.values())) > 1:
            log.warning("axes differ in travel (%s, %s): using %g…%g µm", lo, hi, lo_um, hi_um)
        return StrokeRange(lo_um, hi_um)

    def _time_round_trips(self) -> Readings:
        """Time read-only ticks (after a few unmeasured ones that warm both ends up)."""
        times = []
        readings = self.exchange(None, 0.0)
        for i in range(WARM_UP_TICKS + PROBES_FOR_RATE):
            t = time.perf_counter()
            readings = self.exchange(None, 0.0)
            if i >= WARM_UP_TICKS:
                times.append(time.perf_counter() - t)
        times.sort()
        self.round_trip_s = (statistics.median(times), times[int(0.9 * (len(times) - 1))])
        return readings

    # ----- one tick -----
    def _move_line(self, targets_um: Actuators) -> tuple[bytes, tuple[float, float, float]] | None:
        t = (float(targets_um[0]), float(targets_um[1]), float(targets_um[2]))
        if not all(math.isfinite(v) for v in t):
            raise ValueError(f"targets must be finite, got {t}")
        last = self._last_sent
        if last is not None and all(abs(a - b) <= _SAME_UM for a, b in zip(t, last, strict=True)):
            return None  # the controller holds these already
        args: list[object] = [x for a, v in zip(self.axes, t, strict=True) for x in (a, v)]
        return encode_command("MOV", args), t

    def _make_queries(self) -> None:
        self._q_pos = q.positions(self.axes)
        self._q_ont = q.on_target(self.axes)
        self._q_tsp = q.sensor_values(self.probe_channels)
        self._q_vol = q.voltages(self.axes)
        self._read_lines = [x.line for x in (self._q_pos, self._q_ont, self._q_tsp, self._q_vol)]

    def _transact(self, build: Callable[[], tuple[list[bytes], int]]) -> list[list[str]]:
        if not self.link.connected:
            raise NotConnectedError("not connected to the controller")
        try:
            return self.link.transact_built(build)
        except ControllerError as exc:  # a query went unanswered and ERR? said why
            raise DeviceError(exc.code, exc.text, exc.command) from exc
        except GCSError as exc:
            raise self._lost(exc) from exc

    def _parse(self, answers: list[list[str]]) -> tuple[Readings, int]:
        """Typed values of the tick's four readings, and its ERR? code (0 when not asked)."""
        try:
            pos = self._q_pos.parse(answers[0])
            ont = self._q_ont.parse(answers[1])
            tsp = self._q_tsp.parse(answers[2])
            vol = self._q_vol.parse(answers[3])
            code = q.error_query().parse(answers[4]) if len(answers) > 4 else 0
        except GCSError as exc:
            raise self._lost(exc) from exc
        a = self.axes
        for name, values in (("POS?", pos), ("VOL?", vol)):
            if not all(math.isfinite(v) for v in values.values()):
                raise FaultError(f"{name} answered a non-finite value: {values}")
        readings = Readings(
            t_s=time.monotonic() - self._t0,
            strain_um=_triple(pos, a),
            voltage_v=_triple(vol, a),
            probe_um=_triple(tsp, self.probe_channels),
            on_target=(ont[a[0]], ont[a[1]], ont[a[2]]),
            servo_on=self._servo_on,
        )
        return readings, code

    def _judge(self, readings: Readings, code: int, sets: list[bytes]) -> Readings:
        self._watch_probes(readings.probe_um)
        if not code:
            return readings
        if code == STOPPED and self._stop_error_due:  # our own #24: success, as GCS drivers do
            self._stop_error_due = False
            log.info("controller confirms the stop (error 10 after our #24)")
            return readings
        command = sets[0].decode("cp1252").strip() if sets else "ERR?"
        error = DeviceError(code, error_text(code), command)
        self._last_sent = None  # the controller refused: it holds what it held
        raise error

    def _watch_probes(self, probe_um: tuple[float, float, float] | None) -> None:
        """A probe input that reads NaN, or repeats its reading exactly for FROZEN_TICKS
        ticks (a live one never does), has failed: a fault naming the input."""
        if probe_um is None:
            return
        for ch, v in zip(self.probe_channels, probe_um, strict=True):
            if not math.isfinite(v):
                raise FaultError(f"probe input {ch} reads {v!r}: the sensor or its cable failed")
        last, self._last_probe = self._last_probe, probe_um
        for i in range(3):
            same = last is not None and probe_um[i] == last[i]
            self._same[i] = self._same[i] + 1 if same else 0
            if self._same[i] >= self.frozen_ticks:
                self._same[i] = 0
                raise FaultError(
                    f"probe input {self.probe_channels[i]} frozen: the same reading "
                    f"({probe_um[i]:g} µm) {self.frozen_ticks} times in a row"
                )

    def _lost(self, exc: Exception) -> NotConnectedError:
        self.link.close()
        return NotConnectedError(f"link to the controller lost: {exc}")
