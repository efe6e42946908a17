"""Speed of the simulated stage and controller, and Table III over 10 seeds.

Targets (issue 3): the full closed-loop simulation (plant and inner servo at 10 kHz, outer
loop at 1 kHz) at least 200x faster than real time on one core; one controller update in
at most 20 µs; Table III with the default seed within 2x of the paper, closed loop at
least 5x better than open loop in every DOF. Also the cost of numba: its install size,
the first compile (empty cache) and a warm start. Run: ``python bench/bench_sim.py``.
Figures are medians of repeated runs; on a shared machine expect them to vary.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from sim import paper  # noqa: E402
from sim.controller import Controller  # noqa: E402
from sim.experiments.random_points import random_points  # noqa: E402
from sim.plant import SimulatedStage  # noqa: E402
from sim.plant.closed_loop import ClosedLoop  # noqa: E402
from sim.types import POSE_FIELDS, Pose  # noqa: E402

REPEATS = 5
SEEDS = range(1, 11)


def _median(fn: Callable[[], float]) -> float:
    return statistics.median(fn() for _ in range(REPEATS))


def _loop(mode: str = "closed") -> ClosedLoop:
    stage, ctrl = SimulatedStage(seed=1), Controller()
    ctrl.set_mode(mode)  # type: ignore[arg-type]
    ctrl.set_setpoint(Pose(3.0, -2.0, -400.0))
    loop = ClosedLoop(stage, ctrl)
    loop.run(0.01)  # compile / load the kernel outside the timing
    loop.run(0.01, fused=False)
    return loop


def realtime_factor(fused: bool, sim_s: float) -> float:
    loop = _loop()

    def once() -> float:
        t0 = time.perf_counter()
        loop.run(sim_s, fused=fused)
        return sim_s / (time.perf_counter() - t0)

    return _median(once)


def controller_update_us(n: int = 100_000) -> float:
    ctrl = Controller()
    ctrl.set_mode("closed")
    ctrl.set_setpoint(Pose(3.0, -2.0, -400.0))
    strain, pose = (4.0, 3.0, 5.0), Pose(3.01, -2.0, -399.9)

    def once() -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            ctrl.update(strain, pose, 0.001)
        return (time.perf_counter() - t0) / n * 1e6

    return _median(once)


def stage_advance_us(n: int = 20_000) -> float:
    stage = SimulatedStage(seed=1)
    stage.advance([4.0, 3.0, 5.0], 0.001)

    def once() -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            stage.advance([4.0, 3.0, 5.0], 0.001)
        return (time.perf_counter() - t0) / n * 1e6

    return _median(once)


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


def numba_costs() -> None:
    import llvmlite
    import numba

    size_mb = (
        sum(
            f.stat().st_size
            for pkg in (numba, llvmlite)
            for f in Path(pkg.__file__).parent.rglob("*")
            if f.is_file()
        )
        / 2**20
    )
    code = "from sim.plant.closed_loop import ClosedLoop\n" + _COLD_RUN
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold = _timed_python(code, env)
        warm = _timed_python(code, env)
    bare = _timed_python("import sim.geometry", dict(os.environ))
    print(f"\nnumba {numba.__version__} + llvmlite install size: {size_mb:.0f} MB")
    print(f"process start to first closed-loop tick: cold cache {cold:.2f} s, warm {warm:.2f} s")
    print(f"(python + numpy + the kinematics alone: {bare:.2f} s)")


_COLD_RUN = """
from sim.controller import Controller
from sim.plant import SimulatedStage
from sim.types import Pose
c = Controller(); c.set_mode("closed"); c.set_setpoint(Pose(1.0, 1.0, -100.0))
ClosedLoop(SimulatedStage(), c).run(0.01)
"""


def _timed_python(code: str, env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    return time.perf_counter() - t0


def main() -> None:
    print("Simulated stage: speed on one core (medians of 5; a shared machine varies)")
    fused = realtime_factor(True, 10.0)
    stepwise = realtime_factor(False, 1.0)
    print(f"closed loop, fused kernel (10 kHz servo + 1 kHz outer): {fused:7.0f}x real time")
    print(f"closed loop, tick by tick in Python (server's path):    {stepwise:7.1f}x real time")
    print(f"one Controller.update:        {controller_update_us():6.2f} µs  (target ≤ 20)")
    print(f"one SimulatedStage.advance (1 ms = 10 servo steps): {stage_advance_us():6.2f} µs")
    table3_over_seeds()
    numba_costs()


if __name__ == "__main__":
    main()
