"""Benchmark of the GCS backend against ``microstage emulate`` over loopback; prints figures.

1. back-to-back ticks (``exchange`` with a changing target, then read-only): time per tick
   p50/p99, the rate that gives, and round trips per tick;
2. ticks paced at ``--loop-hz`` on the wall clock, as the control loop runs them: the
   rate achieved and the ticks that overran their period;
3. fault reactions at the backend: a dropped answer (to NotConnectedError, with the
   default 2 s timeout), a cut link, and reconnecting after the emulator restarts;
4. ``microstage gcs survey`` on the emulator: the report's size, its 1 000 timed ticks
   and what it found;
5. the emulator's servo: cycles, wake lateness, CPU share (its own report at exit).

Connect comes first: its time (learning the controller in one probe, switching the servo
on, 61 timed ticks) and what it learnt. The emulator runs in a subprocess, as it would on
its own, so the two do not share an interpreter lock; by default it is the realistic
E-727 (20 kHz servo); ``--servo-rate-hz 10000`` runs it at 10 kHz. Bounded
in time (about 30 s).

    .venv/bin/python bench/bench_gcs.py [--ticks 3000] [--loop-hz 1000] [--seconds 3]
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.common.errors import NotConnectedError  # noqa: E402
from server.gcs.survey import survey  # noqa: E402
from server.stage_process.backends.gcs import PROBES_FOR_RATE, WARM_UP_TICKS, GCSStage  # noqa: E402
from server.web_process.testing import free_port  # noqa: E402
from sim.types import Actuators  # noqa: E402

CLI = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]


EMULATOR_ARGS: list[str] = []


def start_emulator(port: int) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [*CLI, "emulate", "--port", str(port), *EMULATOR_ARGS],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    banner = proc.stdout.readline()
    if "listening" not in banner:
        raise SystemExit(f"emulator did not start: {banner!r}")
    return proc


def stop_emulator(proc: subprocess.Popen[str]) -> str:
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    return out.strip()


def pct(values: list[float], p: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(p / 100 * len(s)))]


def back_to_back(stage: GCSStage, ticks: int) -> None:
    for label, moving in (
        ("moving (MOV + 4 queries + ERR?)", True),
        ("reading (4 queries)", False),
    ):
        times = []
        trips = stage.link.round_trips
        for i in range(ticks):
            target = Actuators(5.0 + 0.001 * (i % 100), 5.0, 5.0) if moving else None
            t0 = time.perf_counter()
            stage.exchange(target, 0.001)
            times.append(time.perf_counter() - t0)
        p50, p99 = statistics.median(times), pct(times, 99)
        per_tick = (stage.link.round_trips - trips) / ticks
        print(
            f"  {label:34s} p50 {p50 * 1e3:.3f} ms  p99 {p99 * 1e3:.3f} ms  "
            f"-> {1 / p50:,.0f} ticks/s   round trips per tick {per_tick:.2f}"
        )


def paced(stage: GCSStage, loop_hz: float, seconds: float) -> None:
    """The control loop's pacing: a fixed grid of deadlines, missed ones skipped."""
    period = 1.0 / loop_hz
    ticks = overruns = 0
    start = time.perf_counter()
    deadline = start + period
    while time.perf_counter() - start < seconds:
        now = time.perf_counter()
        if now < deadline:
            time.sleep(deadline - now)
        missed = int((time.perf_counter() - deadline) // period)
        if missed > 0:
            overruns += missed
            deadline += missed * period
        stage.exchange(Actuators(5.0 + 0.001 * (ticks % 100), 5.0, 5.0), period)
        ticks += 1
        deadline += period
    took = time.perf_counter() - start
    print(f"  paced at {loop_hz:g} Hz for {seconds:g} s: {ticks / took:,.0f} ticks/s achieved, "
          f"{overruns} deadlines skipped after an overrun")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--loop-hz", type=float, default=1000.0)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--servo-rate-hz", type=float, default=20_000.0)
    args = parser.parse_args()
    EMULATOR_ARGS[:] = ["--servo-rate-hz", str(args.servo_rate_hz)]
    port = free_port()
    emu = start_emulator(port)
    stage = GCSStage("127.0.0.1", port, timeout_s=2.0)
    stage.connect()
    connect_report(stage)
    print("1. back-to-back ticks")
    back_to_back(stage, args.ticks)
    print("2. paced ticks")
    paced(stage, args.loop_hz, args.seconds)
    stage.close()
    print("3. fault reactions (backend level)")
    time.sleep(0.2)  # the emulator frees its one client slot when it sees the close
    report = fault_run(GCSStage("127.0.0.1", port, timeout_s=2.0), port, emu)
    print("5. emulator servo (its own report at exit)")
    for line in report:
        print(f"  {line}")


def connect_report(stage: GCSStage) -> None:
    median, p90 = stage.round_trip_s
    learned = stage.info.learned
    print(f"connect: {stage.info.identity}")
    print(
        f"  connect() took {stage.connect_s * 1e3:.1f} ms, {stage.link.round_trips} round "
        f"trips; servo {stage.info.servo_rate_hz:,.0f} Hz, "
        f"switched on {learned['servo_switched_on']}"
    )
    print(
        f"  tick round trip at connect {median * 1e3:.3f} ms median, {p90 * 1e3:.3f} ms p90 "
        f"-> max_rate_hz {stage.info.max_rate_hz:,.0f}"
    )
    print(
        f"  record: {learned['record']}; degraded: {learned['degraded']}; "
        f"refusal: {stage.info.refusal or 'none'}"
    )


def survey_run(port: int) -> None:
    started = time.perf_counter()
    report = survey("127.0.0.1", port, timeout_s=2.0)
    took = time.perf_counter() - started
    size = len(json.dumps(report, indent=1))
    ticks, findings = report["ticks"], report["findings"]
    assert isinstance(ticks, dict)
    assert isinstance(findings, dict)
    print(
        f"  report {size:,} bytes, {len(report['answers'])} answers, {took:.2f} s "  # type: ignore[arg-type]
        f"(1 000 ticks: median {ticks['median_ms']:.3f} ms, p99 {ticks['p99_ms']:.3f} ms, "
        f"{ticks['ticks_per_s']:,.0f} ticks/s, {ticks['round_trips_per_tick']:.2f} round "
        f"trips each; loop rate {findings['loop_rate_hz']} Hz)"
    )
    print(
        f"  unanswered: {findings['unanswered']}; unsafe: {findings['unsafe']}; "
        f"record trigger: {findings['record_trigger']}"
    )


def fault_run(stage: GCSStage, port: int, emu: subprocess.Popen[str]) -> list[str]:
    stage.connect()
    stage.link.write([b"EMU DROP 1\n"])
    t0 = time.perf_counter()
    try:
        stage.exchange(None, 0.001)
    except NotConnectedError:
        print(f"  dropped answer -> NotConnectedError after {time.perf_counter() - t0:.3f} s "
              "(2 s timeout, then ERR?)")  # fmt: skip
    time.sleep(0.2)  # the emulator frees its one client slot when it sees the close
    stage.connect()
    stage.link.write([b"EMU DISCONNECT 1\n"])
    t0 = time.perf_counter()
    try:
        stage.exchange(None, 0.001)
    except NotConnectedError:
        print(
            f"  cut link       -> NotConnectedError after {(time.perf_counter() - t0) * 1e3:.2f} ms"
        )
    time.sleep(0.2)  # the emulator frees its one client slot when it sees the close
    print("4. microstage gcs survey on the emulator")
    survey_run(port)
    reports = [stop_emulator(emu)]
    emu2 = start_emulator(port)
    t0 = time.perf_counter()
    stage.connect()
    print(f"  emulator restarted -> connect() (incl. its {WARM_UP_TICKS + PROBES_FOR_RATE + 1} "
          "ticks) took "
          f"{(time.perf_counter() - t0) * 1e3:.1f} ms")  # fmt: skip
    stage.close()
    reports.append(stop_emulator(emu2))
    return reports


if __name__ == "__main__":
    main()
