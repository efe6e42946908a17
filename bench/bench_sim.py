"""The simulator's three speed targets, each as a factor of real time.

1. The kernel: the closed loop (10 kHz plant and inner servo, 1 kHz control law) run
   fused in one compiled call, ``ClosedLoop.run``; target >= 1000x.
2. The server's per-tick path: ``ControlLoop.step()`` on a virtual clock with the
   ``SimStage`` backend, closed loop, one 1 ms tick each (controller update, plant
   advance, probe read and transform, snapshot); target >= 100x.
3. A 200-point ``microstage experiment random-points --n 200`` (120 s simulated), timed
   from process start, imports included, with a warm kernel cache; target >= 600x.

Times are CPU time of this process (1, 2) or of the child (3, wall time printed beside
it): on a shared machine wall time measures the neighbours. Each figure is the best of
``REPEATS`` runs, with their median beside it: what the neighbours of a shared virtual
machine add (this one's speed swings by 2x within minutes) only ever lengthens a run, so
the shortest is the code's own time (``timeit``'s reasoning). The load average is printed
with the figures. Run: ``python bench/bench_sim.py``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from server.common.events import EventBus  # noqa: E402
from server.stage_process.backends.sim import SimStage  # noqa: E402
from server.stage_process.console import StageConsole  # noqa: E402
from server.stage_process.loop import ControlLoop  # noqa: E402
from sim import paper  # noqa: E402
from sim.controller import Controller  # noqa: E402
from sim.experiments.random_points import random_points  # noqa: E402
from sim.kinematics import StageKinematics  # noqa: E402
from sim.plant import SimulatedStage, bind  # noqa: E402
from sim.plant.closed_loop import ClosedLoop  # noqa: E402
from sim.types import POSE_FIELDS, Pose  # noqa: E402

REPEATS = 9
SEEDS = range(
    1, 11
)  # Table III, by hand: python -c "import bench.bench_sim as b; b.table3_over_seeds()"
GOAL = Pose(3.0, -2.0, -400.0)


def _best_and_median(fn: Callable[[], float], repeats: int = REPEATS) -> tuple[float, float]:
    """(the fastest, the median) of ``repeats`` runs of fn, which returns a duration."""
    runs = [fn() for _ in range(repeats)]
    return min(runs), statistics.median(runs)


def kernel_factor(sim_s: float = 5.0) -> tuple[float, float]:
    """Simulated seconds per CPU second of the fused closed loop: (best, median)."""
    ctrl = Controller()
    ctrl.set_mode("closed")
    ctrl.set_setpoint(GOAL)
    loop = ClosedLoop(SimulatedStage(seed=1), ctrl)
    loop.run(0.01)

    def once() -> float:
        t0 = time.process_time()
        loop.run(sim_s)
        return time.process_time() - t0

    best_s, median_s = _best_and_median(once)
    return sim_s / best_s, sim_s / median_s


def tick_us(n: int = 2000) -> tuple[float, float]:
    """CPU µs of one ControlLoop.step() (1 ms of loop time) with SimStage, closed loop:
    (best, median)."""
    ctrl = Controller()
    loop = ControlLoop(
        SimStage(seed=1),
        ctrl,
        StageKinematics.from_jacobian(ctrl.config.jacobian),
        EventBus(None),
        clock="virtual",
    )
    first = loop.open()  # connected, or every tick would return at once, measuring nothing
    assert first is not None
    loop.attach(first)
    console = StageConsole(loop)  # requests and the loop mode are administered beside the loop
    console.set_mode("closed", "bench")
    console.request_move(GOAL, "bench")
    loop.advance(0.1)

    def once() -> float:
        t0 = time.process_time()
        for _ in range(n):
            loop.step()
        return (time.process_time() - t0) / n * 1e6

    return _best_and_median(once)


def cli_run() -> tuple[float, float, float]:
    """(simulated s, child CPU s, wall s) of one 200-point random-points process."""
    cmd = [sys.executable, "-m", "server.cli", "experiment", "random-points", "--n", "200"]
    # A user's Python writes bytecode caches; PYTHONDONTWRITEBYTECODE (set by some test
    # harnesses) would make every run compile the project's sources again (~70 ms).
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([*cmd, "--json"], check=True, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return float(json.loads(done.stdout)["simulated_s"]), cpu, wall


def table3_over_seeds() -> None:
    rows = {"open": [], "closed": []}  # type: dict[str, list[list[float]]]
    true_rows: list[list[float]] = []
    for seed in SEEDS:
        r = random_points(11, seed)
        for mode in rows:
            rows[mode].append(list(r.loops[mode].mean_abs_error))
        true_rows.append(list(r.loops["closed"].mean_true_abs_error))
    print("\nTable III over seeds 1-10 (11 points each): mean ± std [min … max]")
    print(f"{'':14}{'ours':>38}{'paper':>8}{'seed 1':>9}")
    for mode, vals in rows.items():
        a = np.array(vals)
        for k, f in enumerate(POSE_FIELDS):
            ref = paper.TABLE3_MEAN_ABS_ERROR[mode][f]
            v = a[:, k]
            spread = f"{v.mean():.4f} ± {v.std():.4f} [{v.min():.4f} … {v.max():.4f}]"
            print(f"{mode + ' ' + f:18}{spread:>34}{ref:8.2f}{a[0, k]:9.4f}")
    o, c = np.array(rows["open"]), np.array(rows["closed"])
    ratio = o / c
    print("open/closed ratio per seed, min over seeds (x, y, γ):", np.round(ratio.min(axis=0), 1))
    within = np.all((o[0] / _paper("open") <= 2) & (o[0] / _paper("open") >= 0.5)) and np.all(
        (c[0] / _paper("closed") <= 2) & (c[0] / _paper("closed") >= 0.5)
    )
    print(f"seed 1 within 2x of every Table III entry: {bool(within)}")
    t = np.array(true_rows)
    print("closed loop true error (simulator's truth), mean over seeds:", np.round(t.mean(0), 4))


def _paper(mode: str) -> np.ndarray:
    return np.array([paper.TABLE3_MEAN_ABS_ERROR[mode][f] for f in POSE_FIELDS])


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; kernel: "
          f"{bind().backend}")  # fmt: skip
    k, k_median = kernel_factor()
    print(
        f"1. kernel, fused closed loop:     {k:7.0f}x real time   (target >= 1000;"
        f" median {k_median:.0f}x)"
    )
    us, us_median = tick_us()
    print(
        f"2. server tick, ControlLoop.step: {1e3 / us:7.1f}x real time   (target >= 100;"
        f" {us:.1f} µs per 1 ms tick; median {us_median:.1f} µs = {1e3 / us_median:.0f}x)"
    )
    cli_run()  # warm: the kernel extension and the bytecode caches exist from here on
    runs = [cli_run() for _ in range(5)]
    sim_s = runs[0][0]
    cpu, cpu_median = min(r[1] for r in runs), statistics.median(r[1] for r in runs)
    wall = min(r[2] for r in runs)
    print(
        f"3. random-points --n 200 process: {sim_s / cpu:7.0f}x real time   (target >= 600;"
        f" {sim_s:.0f} s simulated in {cpu:.2f} s CPU, {wall:.2f} s wall = {sim_s / wall:.0f}x;"
        f" median {cpu_median:.2f} s CPU = {sim_s / cpu_median:.0f}x)"
    )
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
