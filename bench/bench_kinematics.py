"""Speed of the stage model: one exact forward solve, and the linear maps over 1e6 poses.

Targets: an exact forward solve in at most 20 µs; the linear forward and inverse
maps at 1 million poses per second or more, on one core. Run: ``python bench/bench_kinematics.py``.
Figures are medians of repeated runs; on a shared machine expect them to vary.
"""

from __future__ import annotations

import os

# One core: keep BLAS from spreading the 1e6-pose matrix products over threads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import statistics  # noqa: E402
import timeit  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from sim.geometry import forward, forward_many  # noqa: E402
from sim.linear import LinearKinematics  # noqa: E402

N_POSES = 1_000_000
REPEATS = 7


def _median_s(fn: Callable[[], object], number: int) -> float:
    """Median over REPEATS of the time per call, seconds."""
    return statistics.median(timeit.repeat(fn, number=number, repeat=REPEATS)) / number


def main() -> None:
    rng = np.random.default_rng(0)
    l_um = rng.uniform(0.0, 10.0, (N_POSES, 3))
    samples = [tuple(row) for row in l_um[:1000].tolist()]
    it = iter(samples * 1000)
    forward(samples[0])  # build the per-geometry constants outside the timing
    t_exact = _median_s(lambda: forward(next(it)), 20_000 // REPEATS)
    t_many = _median_s(lambda: forward_many(l_um[:10_000]), 5) / 10_000
    print(f"exact forward, one solve:        {t_exact * 1e6:8.2f} µs   (target ≤ 20 µs)")
    print(f"exact forward_many, per row:     {t_many * 1e6:8.2f} µs   (batch of 10 000)")
    for name in ("experimental", "theoretical"):
        kin = LinearKinematics.named(name)
        poses = kin.forward(l_um)
        t_fwd = _median_s(lambda kin=kin: kin.forward(l_um), 3)
        t_inv = _median_s(lambda kin=kin, poses=poses: kin.inverse(poses), 3)
        print(
            f"linear {name:<12} forward: {N_POSES / t_fwd / 1e6:6.1f} M poses/s, "
            f"inverse: {N_POSES / t_inv / 1e6:6.1f} M poses/s   (target ≥ 1 M/s)"
        )


if __name__ == "__main__":
    main()
