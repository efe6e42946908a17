"""A scan played by a GCS controller's wave generator, recorded by its data recorder.

The actuator targets of every sample are computed ahead by the one control law
(``law_targets``: a copy of the loop's controller, streamed the path at the table rate
with the plan's feed-forward, its closed-loop correction held at what it had reached at
the start, since the console cannot correct while the generator owns the axes). The loop
turns passive (it reads the stage every tick, commands nothing), the tables go up and are
read back (``server.gcs.wave.WaveRun``), the recorder and the generators start on one
servo cycle, ``#9`` is polled until they stop (a cancel sends ``WGO … 0``, a halt #24),
then the record is read back and the loop takes the position the controller holds.

What the scan saw: the probes' pose from the console's own ticks, each placed on the
controller's clock by its gauge reading (``server.stage_process.scan_align``; without a
record, at its time stamp on the console's clock, which the ``WGO``'s round trip puts
within half of it of the controller's), and the pose the controller's recorded strain
gauges give, the wave's model-error correction taken out, at each sample's time on the
servo clock (row i at i · RTR cycles, sample k at k · WTR cycles from the start).
"""

from __future__ import annotations

import copy
import math
from typing import Protocol, runtime_checkable

import numpy as np

from server.common.errors import FaultError, LimitError
from server.gcs.firmware import record_rate_cycles
from server.gcs.learn import Facts
from server.gcs.recording import Table
from server.gcs.records import RecordDesk
from server.gcs.wave import WaveFacts, WaveRun
from server.stage_process.console import StageConsole
from server.stage_process.scan_align import probes_on_path
from server.stage_process.scan_record import Followed, ScanJob, TickTrace
from server.stage_process.scan_stream import command
from server.stage_process.stream_feed import Passive
from sim.scan import build_path
from sim.types import FloatArray

POLL_S = 0.02  # between #9 polls while the generator runs
_PASSIVE_S = 2.0  # loop time the loop may take to turn passive or active again
_POSE = ("measured_x_um", "measured_y_um", "measured_gamma_urad")


@runtime_checkable
class WaveStage(Protocol):
    """A stage that can play a path itself (the ``gcs`` backend): its wave generator and
    the recorder plan learnt at connect."""

    facts: Facts | None
    records: RecordDesk

    def wave_facts(self) -> WaveFacts: ...

    def wave_run(self, rate_cycles: int) -> WaveRun: ...


def law_targets(console: StageConsole, job: ScanJob) -> tuple[FloatArray, FloatArray]:
    """The actuator targets (n, 3) the control law commands at each sample (module doc),
    and the closed loop's correction it holds (x µm, y µm, γ µrad)."""
    with console.loop.between_ticks():
        ctl = copy.deepcopy(console.loop.controller)
    traj, servo, ff = job.trajectory, job.plan.servo, job.body.feedforward
    zero = (0.0, 0.0, 0.0)
    ctl.start_stream(ctl.reference, servo.lag_s if ff else zero, servo.lag2_s2 if ff else zero)
    dt = 1.0 / traj.rate_hz
    pos, vel, acc = (a.tolist() for a in (job.reference, traj.velocity, traj.acceleration))
    out = np.empty((len(traj), 3))
    gauge = ctl.update(zero, None, 0.0).targets_um  # the gauges read what they are sent
    for k in range(len(traj)):
        ctl.stream(pos[k], vel[k], acc[k])
        gauge = ctl.update(gauge, None, dt).targets_um
        out[k] = gauge
    return out, np.array(ctl.correction)


def _set_passive(console: StageConsole, owner: str, on: bool) -> None:
    cmd = Passive(on)
    if on:
        command(console, owner, cmd)
    else:  # always applied: the loop must take the position back
        console.loop.enqueue(cmd)
    if not console.wait_until(lambda s: cmd.applied.is_set(), _PASSIVE_S):
        raise FaultError(f"the loop did not turn {'passive' if on else 'active'} in time")


def check_wave(stage: object, n: int, rate_hz: float) -> None:
    """Refuse, before anything moves, a path this controller cannot play: no three wave
    generators (FaultError), or more points per table than ``WMS?`` (LimitError)."""
    if not isinstance(stage, WaveStage):
        raise FaultError("this stage has no wave generator")
    facts = stage.wave_facts()
    if facts.generators < 3:
        raise FaultError(f"this controller has {facts.generators} wave generators, a scan "
                         f"needs three ({facts.why})")  # fmt: skip
    if n > facts.table_points:
        raise LimitError(
            f"the path needs {n} points per wave table at {rate_hz:g} Hz; the controller's "
            f"tables hold {facts.table_points} (WMS?): a shorter or faster scan"
        )


def wave(console: StageConsole, job: ScanJob, trace: TickTrace) -> Followed:
    """Play ``job``'s trajectory on the controller (module docstring); what it saw."""
    stage = console.stage
    if not isinstance(stage, WaveStage):
        raise FaultError(f"the {stage.info.kind} stage has no wave generator")
    traj, plan = job.trajectory, job.plan
    targets, correction = law_targets(console, job)
    tables = stage.records.plan.tables
    n_tables = stage.facts.record_tables if stage.facts is not None else 0
    rtr = record_rate_cycles(stage.info.servo_rate_hz, max(n_tables, 1), traj.duration_s + 0.05)
    _set_passive(console, job.owner, True)
    try:
        run = stage.wave_run(plan.rate_cycles)
        run.upload(targets, lambda f: job.progress("uploading", f))
        worst_um = run.check(targets)
        t0 = run.start(tables, rtr)
        status, message, elapsed_s = _play(console, job, run, trace, t0)
        record = _record(run, tables, rtr, elapsed_s, job) if tables else {}
    finally:
        _set_passive(console, job.owner, False)
    trace.pull()
    k = min(len(traj), math.floor(elapsed_s * plan.rate_hz + 1e-9) + 1)
    record.update(upload_check_um=worst_um, wtr_cycles=plan.rate_cycles, t0_s=t0)
    gauge, measured = _gauge(console, record), _probes_at(trace, t0 + traj.t_s)
    if gauge is not None and trace.columns:
        cols = {name: trace.column(name) for name in trace.columns}
        path = build_path(job.body.to_spec())
        rate = float(record["rate_hz"])  # type: ignore[arg-type]
        measured, record["clock_offset_s"] = probes_on_path(cols, gauge, rate, t0, path, traj.t_s)
    return Followed(
        status=status,
        message=message,
        samples=k,
        measured=measured,
        targets=targets,
        gauge=None if gauge is None else _at_samples(console, gauge, record, traj.t_s, correction),
        t0_s=t0,
        controller=record,
    )


def _play(
    console: StageConsole, job: ScanJob, run: WaveRun, trace: TickTrace, t0: float
) -> tuple[str, str | None, float]:
    """Poll the generator until it stops; (status, message, seconds it ran)."""
    duration = job.trajectory.duration_s
    while True:
        console.wait_until(lambda s: s.halted or s.fault is not None, POLL_S)
        now = console.snapshot().t_s
        trace.pull()
        job.progress("running", min(1.0, (now - t0) / duration))
        snap = console.snapshot()
        if snap.halted or snap.fault is not None:
            return "cancelled", snap.fault or "stopped by a halt", min(duration, now - t0)
        if job.cancel.is_set():
            run.stop()
            return "cancelled", "cancelled by request", min(duration, now - t0)
        if not run.running():
            return _why_stopped(console, now - t0, duration)


# A generator seen stopped this much before the path's end was stopped by someone else:
# more than a poll and the link's round trip, less than any path worth playing.
_EARLY_S = 0.1


def _why_stopped(
    console: StageConsole, elapsed_s: float, duration_s: float
) -> tuple[str, str | None, float]:
    """The generator stopped: completed, or cancelled when a halt stopped it (the halt's
    #24 reaches the controller before its tick publishes ``halted``) or it stopped early."""
    with console.loop.gate.lock:
        halted, fault = console.loop.gate.halted, console.loop.gate.fault
    if halted or fault is not None:
        return "cancelled", fault or "stopped by a halt", min(duration_s, elapsed_s)
    if elapsed_s < duration_s - _EARLY_S:
        return "cancelled", (
            f"the controller's wave generator stopped at {elapsed_s:.2f} s of "
            f"{duration_s:.2f} s, not by this console"
        ), elapsed_s  # fmt: skip
    return "completed", None, duration_s


def _record(
    run: WaveRun, tables: tuple[Table, ...], rtr: int, elapsed_s: float, job: ScanJob
) -> dict[str, object]:
    """The controller's record of the scan, read back (columns named with units)."""
    points = math.floor(elapsed_s * run.servo_rate_hz / rtr) + 1
    count = run.wait_recorded(points, tables[0].number, 2.0)
    values, sample_s, sources = run.read_record(
        min(points, count), tables, lambda f: job.progress("reading", f)
    )
    return {
        "columns": {t.name: values[:, i].tolist() for i, t in enumerate(tables)},
        "rate_hz": 1.0 / sample_s if values.size else math.nan,
        "rtr_cycles": rtr,
        "points": len(values),
        "sources": list(sources),
    }


def _probes_at(trace: TickTrace, t_s: FloatArray) -> FloatArray:
    """The probes' pose from the console's ticks at times ``t_s`` (NaN outside them)."""
    out = np.full((len(t_s), 3), math.nan)
    if not trace.columns:
        return out
    t = trace.column("t_s")
    for i, name in enumerate(_POSE):
        v = trace.column(name)
        ok = np.isfinite(v)
        if ok.sum() >= 2:
            out[:, i] = np.interp(t_s, t[ok], v[ok], left=math.nan, right=math.nan)
    return out


def _gauge(console: StageConsole, record: dict[str, object]) -> FloatArray | None:
    """The recorded gauges (rows, 3), µm; None without them."""
    cols, rate = record.get("columns"), record.get("rate_hz")
    names = [f"gauge_{k}_um" for k in (1, 2, 3)]
    if not isinstance(cols, dict) or not isinstance(rate, float) or not math.isfinite(rate):
        return None
    if not all(n in cols for n in names):
        return None
    return np.column_stack([np.asarray(cols[n], dtype=np.float64) for n in names])


def _at_samples(
    console: StageConsole, gauge: FloatArray, record: dict[str, object], t_s: FloatArray,
    correction: FloatArray,
) -> FloatArray:  # fmt: skip
    """The pose the model puts at the recorded gauges, less the correction the wave
    carried (so what is left is tracking), at the samples' times."""
    pose = console.kinematics.exact.forward(gauge) - correction
    t_rec = np.arange(len(gauge)) / float(record["rate_hz"])  # type: ignore[arg-type]
    return np.column_stack(
        [np.interp(t_s, t_rec, pose[:, i], left=math.nan, right=math.nan) for i in range(3)]
    )
