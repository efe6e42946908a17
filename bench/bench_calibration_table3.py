"""Table III in open loop on the console, with eq. 5 and after applying a quadratic calibration.

Runs in one process on the virtual clock (``create_app`` with ``clock="virtual"``): a
``random_points`` open-loop run with eq. 5, a ``calibrate`` run (random design, quadratic
model), ``POST /api/calibration {"run_id"}``, and the same ``random_points`` run again.
Prints the mean absolute errors (measured by the probes, and true) per seed, and their mean.

    PYTHONPATH=$PWD python bench/bench_calibration_table3.py [seeds...]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.in_process import create_app

DOFS = ("x_um", "y_um", "gamma_urad")


def _run(c: TestClient, **body: Any) -> dict[str, Any]:
    run_id = c.post("/api/runs", json=body).json()["id"]
    while (done := c.get(f"/api/runs/{run_id}").json())["status"] == "running":
        time.sleep(0.05)
    if done["status"] != "completed":
        raise RuntimeError(done)
    done["id"] = run_id
    return done


def one_seed(seed: int) -> dict[str, dict[str, float]]:
    settings = Settings(clock="virtual", data_dir=Path(tempfile.mkdtemp()), view3d=False)
    out: dict[str, dict[str, float]] = {}
    with TestClient(create_app(settings)) as c:
        before = _run(c, kind="random_points", n=11, seed=seed, loop="open")["result"]
        cal = _run(c, kind="calibrate", design="random", model="quadratic", n_design=60,
                   readings=20, n_holdout=40, seed=seed)  # fmt: skip
        c.post("/api/calibration", json={"run_id": cal["id"]}).raise_for_status()
        after = _run(c, kind="random_points", n=11, seed=seed, loop="open")["result"]
    for name, res in (("eq5", before), ("quadratic", after)):
        out[f"{name} measured"] = res["mean_abs_error"]["open"]
        out[f"{name} true"] = res["mean_true_abs_error"]["open"]
    return out


def main(seeds: list[int]) -> None:
    rows: dict[str, list[dict[str, float]]] = {}
    for seed in seeds:
        for name, err in one_seed(seed).items():
            rows.setdefault(name, []).append(err)
            print(seed, name, " ".join(f"{err[d]:.4f}" for d in DOFS), flush=True)
    print("mean over seeds", seeds)
    for name, errs in rows.items():
        means = [sum(e[d] for e in errs) / len(errs) for d in DOFS]
        print(f"| {name} | " + " | ".join(f"{m:.3f}" for m in means) + " |")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1, 2, 3, 4, 5])
