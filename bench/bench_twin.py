"""The digital twin's cost per tick, beside the console's tick, and how fast it finds faults.

Issue 27 asks the twin to cost at most 10 % of a 1 kHz tick. The stage process runs it
off the tick path on the recorder's rows, in batches at 10-50 Hz; what it costs per row
is measured here for batches of 20 to 1000 rows (1 kHz rows: 50 Hz to 1 Hz), split into
the compiled kernel (``CompiledTwin.step``: the model and the running sums) and the rest
of the tests (``Detector.process``: thresholds, naming, the gain fits), against the CPU
time of one ``ControlLoop.step()`` with ``SimStage`` (``bench_sim.tick_us``). The twin is
calibrated on 30 s of random moves in closed loop first, and each figure is the best of
``REPEATS`` runs over 20 s of rows (CPU time of this process), with the median beside
it: neighbours on a shared machine only ever lengthen a run. ``--faults`` also prints,
for each fault of the issue in both loop modes, the first alarm after it and its time,
and the first gain alarm with its estimate (watched 3 s past the fault at least);
``--normal`` runs 10.5 minutes of normal operation for seeds 31-38 in both loop modes
(a few minutes) and prints the alarms and how close each test came to its threshold.
Run: ``python bench/bench_twin.py [--faults] [--normal]``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import copy  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from bench.bench_sim import tick_us  # noqa: E402
from sim.kinematics import StageKinematics  # noqa: E402
from sim.twin import TwinMonitor  # noqa: E402
from sim.twin.scenario import (  # noqa: E402
    Fault,
    ProbeDrift,
    ProbeGain,
    Recording,
    Scenario,
    ServoDrop,
    Stiffness,
    StrokeLoss,
    run_scenario,
)

REPEATS = 7
BATCHES = (20, 50, 100, 200, 1000)
CALIBRATION_ROWS = 31_000
WATCHED_ROWS = 20_000


def _feed(mon: TwinMonitor, rec: Recording, batch: int) -> None:
    for s in range(0, len(rec), batch):
        p = rec.slice(s, s + batch)
        mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um)


def _per_row_us(calibrated: TwinMonitor, rec: Recording, batch: int, part: str) -> list[float]:
    """CPU µs per row of ``part`` ("all", "model"), one figure per repeat."""
    runs = []
    for _ in range(REPEATS):
        mon = copy.deepcopy(calibrated)
        t0 = time.process_time()
        if part == "model":  # the kernel's rows alone: model and running sums
            for s in range(0, len(rec), batch):
                p = rec.slice(s, s + batch)
                mon._twin.step(p.t_s, p.targets_um, p.gauges_um, p.probes_um)
        else:
            _feed(mon, rec, batch)
        runs.append((time.process_time() - t0) / len(rec) * 1e6)
    return runs


def cost() -> None:
    rec = run_scenario(Scenario(60.0, seed=5, mode="closed"))
    mon = TwinMonitor(StageKinematics.default())
    _feed(mon, rec.slice(0, CALIBRATION_ROWS), 1000)
    assert mon.state == "monitoring"
    watched = rec.slice(CALIBRATION_ROWS, CALIBRATION_ROWS + WATCHED_ROWS)
    tick_best, tick_median = tick_us()
    print(f"console tick, ControlLoop.step with SimStage: {tick_best:.1f} µs "
          f"(median {tick_median:.1f}); 10 % of it: {tick_best / 10:.2f} µs")  # fmt: skip
    print("batch rows   twin µs/row (median)  kernel µs/row   tests µs/row   share of a tick")
    for batch in BATCHES:
        total = _per_row_us(mon, watched, batch, "all")
        model = _per_row_us(mon, watched, batch, "model")
        best, tests = min(total), min(total) - min(model)
        print(f"{batch:10d}   {best:6.2f} ({statistics.median(total):6.2f})"
              f"{min(model):15.2f}{tests:15.2f}{100 * best / tick_best:15.1f} %")  # fmt: skip


def _faults(at_s: float) -> list[tuple[str, Fault, float]]:
    """(what, fault, the issue's time to find it)."""
    out: list[tuple[str, Fault, float]] = []
    out += [(f"probe {c} drift 10 nm/s", ProbeDrift(c, 0.01, at_s), 5.0) for c in (1, 2, 3)]
    out += [(f"probe {c} gain +2 %", ProbeGain(c, 1.02, at_s), 1.0) for c in (1, 2, 3)]
    out += [(f"PZT {a} stroke -5 %, gauge sees it", StrokeLoss(a, 0.95, at_s), 1.0)
            for a in (1, 2, 3)]  # fmt: skip
    out += [(f"PZT {a} stroke -5 % after the gauge", StrokeLoss(a, 0.95, at_s, False), 1.0)
            for a in (1, 2, 3)]  # fmt: skip
    out += [(f"servo {a} drops", ServoDrop(a, at_s), 1.0) for a in (1, 2, 3)]
    out += [("hinges 10 % stiffer", Stiffness(1.1, at_s), 1.0)]
    out += [("hinges 10 % softer", Stiffness(0.9, at_s), 1.0)]
    return out


def faults() -> None:
    """The first alarm after each fault, which starts 33 s into a run (30 s calibrate)."""
    at_s = 33.0
    print("\nfault                               loop     first alarm after it"
          "          first gain alarm               target")  # fmt: skip
    for what, fault, target_s in _faults(at_s):
        for mode in ("open", "closed"):
            rec = run_scenario(Scenario(at_s + max(target_s, 2.0) + 1.0, seed=9, mode=mode,
                                        faults=(fault,)))  # fmt: skip
            mon = TwinMonitor(StageKinematics.default())
            alarms = []
            for s in range(0, len(rec), 100):
                p = rec.slice(s, s + 100)
                alarms += mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um).alarms
            early = [a for a in alarms if a.t_s < at_s]
            late = sorted((a for a in alarms if a.t_s >= at_s), key=lambda a: a.t_s)
            first = (f"{late[0].signal} {late[0].kind} after {late[0].t_s - at_s:.3f} s"
                     if late else "none")  # fmt: skip
            gains = [a for a in late if a.kind == "gain"]
            gain = (f"{gains[0].signal} {gains[0].estimate:+.4f} at {gains[0].t_s - at_s:.2f} s"
                    if gains else "none")  # fmt: skip
            flag = f"   ({len(early)} before it)" if early else ""
            print(f"{what:36s}{mode:9s}{first:30s}{gain:31s}{target_s:4.0f} s{flag}")


def normal(seeds: range = range(31, 39), duration_s: float = 630.0) -> None:
    """Normal operation: the whole lifecycle over 10.5 minutes of random moves per seed and
    loop mode (calibrating on the first 30 s); alarms, and how close each test came."""
    print("\nseed  loop     alarms   closest to its threshold: step  drift")
    for seed in seeds:
        for mode in ("open", "closed"):
            rec = run_scenario(Scenario(duration_s, seed=seed, mode=mode))
            mon = TwinMonitor(StageKinematics.default())
            alarms, closest = 0, {"step": 0.0, "drift": 0.0}
            for s in range(0, len(rec), 100):
                p = rec.slice(s, s + 100)
                alarms += len(mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um).alarms)
                for lv in mon.levels():
                    if lv.kind in closest:
                        closest[lv.kind] = max(closest[lv.kind], lv.value / lv.threshold)
            print(f"{seed:4d}  {mode:7s}{alarms:7d}{closest['step']:32.2f}{closest['drift']:7.2f}")


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    cost()
    if "--faults" in sys.argv:
        faults()
    if "--normal" in sys.argv:
        normal()


if __name__ == "__main__":
    main()
