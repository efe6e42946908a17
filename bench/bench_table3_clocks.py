"""Table III on the live console (wall clock, as an operator runs it) beside the command
line's virtual clock, on the same seeds: the mean absolute errors per loop, measured by the
probes and true, and how long the live run took.

    PYTHONPATH=$PWD python bench/bench_table3_clocks.py [--stage-address HOST:PORT] [seeds...]

With ``--stage-address`` the live console drives a PI controller (or the emulator:
``microstage emulate --port 50000``) instead of the simulated stage; the virtual clock's
column is always the simulator's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.in_process import create_app
from sim.experiments.random_points import random_points

DOFS = ("x_um", "y_um", "gamma_urad")


def live(seed: int, address: str | None) -> tuple[dict[str, Any], float]:
    """One random_points run of 11 points, both loops, through POST /api/runs."""
    extra: dict[str, Any] = {}
    if address:
        extra = {"stage": "gcs", "stage_options": {"address": address}, "loop_hz": 500}
    settings = Settings(data_dir=Path(tempfile.mkdtemp()), view3d=False, realtime=False, **extra)  # type: ignore[arg-type]
    with TestClient(create_app(settings)) as c:
        started = time.monotonic()
        run_id = c.post("/api/runs", json={"n": 11, "seed": seed, "loop": "both"}).json()["id"]
        while (done := c.get(f"/api/runs/{run_id}").json())["status"] == "running":
            time.sleep(0.05)
        took = time.monotonic() - started
    if done["status"] != "completed":
        raise RuntimeError(done)
    return done["result"], took


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seeds", nargs="*", type=int, default=[1, 2, 3])
    ap.add_argument("--stage-address", default=None, help="a PI controller's HOST:PORT")
    args = ap.parse_args()
    print("x µm, y µm, γ µrad: mean absolute error of 11 points")
    print("seed loop   | live measured | live true | virtual measured | virtual true | live s")
    for seed in args.seeds:
        result, took = live(seed, args.stage_address)
        virtual = random_points(11, seed).loops
        for mode in ("open", "closed"):
            lm = result["mean_abs_error"][mode]
            lt = result["mean_true_abs_error"].get(mode)
            vm, vt = virtual[mode].mean_abs_error, virtual[mode].mean_true_abs_error

            def row(d: Any) -> str:
                if d is None:
                    return "—"
                vals = [d[k] for k in DOFS] if isinstance(d, dict) else list(d)
                return f"{vals[0]:.4f} {vals[1]:.4f} {vals[2]:.3f}"

            print(
                f"{seed:4d} {mode:6s} | {row(lm)} | {row(lt)} | {row(vm)} | {row(vt)} | {took:.1f}"
            )


if __name__ == "__main__":
    main()
