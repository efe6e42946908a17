"""Tables II/III on the live console read each point as the command line does on its
virtual clock (on target, then the settling time): their closed-loop errors agree, and
γ's is the paper's, not the ~0.25 µrad of points read at the first on-target report."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.in_process import create_app
from sim import paper
from sim.experiments.random_points import random_points
from tests.console_fixtures import wait_run_finished

pytestmark = pytest.mark.slow
SEEDS = (1, 2)


def _live_closed_loop(tmp_path: Path, seed: int) -> tuple[dict[str, float], dict[str, float]]:
    app = create_app(Settings(data_dir=tmp_path / f"live-{seed}", view3d=False, realtime=False))
    with TestClient(app) as client:
        run = client.post("/api/runs", json={"n": 11, "seed": seed, "loop": "closed"})
        assert run.status_code == 201, run.text
        done = wait_run_finished(client, run.json()["id"])
    assert done["status"] == "completed", done
    result = done["result"]
    assert all(p["settled"] for p in done["points"]), "a point was read before it settled"
    return result["mean_abs_error"]["closed"], result["mean_true_abs_error"]["closed"]


def test_the_live_console_and_the_virtual_clock_agree_on_table_iii(tmp_path: Path) -> None:
    paper_gamma = paper.TABLE3_MEAN_ABS_ERROR["closed"]["gamma_urad"]
    measured_gamma = []
    for seed in SEEDS:
        measured, true = _live_closed_loop(tmp_path, seed)
        virtual = random_points(11, seed, loops=("closed",)).loops["closed"]
        assert virtual.mean_true_abs_error is not None
        print(f"seed {seed}: live {measured}, true {true}; virtual {virtual.mean_abs_error}")
        # The probes' own noise sets the measured mean: ~0.11 ± 0.025 µrad over 11 points,
        # drawn independently on each clock, so the two differ by 0.036 rms: 4 of those.
        # (A run that read its points too early is caught by the truth below, not by this.)
        assert abs(measured["gamma_urad"] - virtual.mean_abs_error.gamma_urad) < 0.15, measured
        # The truth is far inside it on both clocks (first-report reads left it at ~0.25 µrad).
        assert true["gamma_urad"] < 0.1, true
        assert virtual.mean_true_abs_error.gamma_urad < 0.1
        for dof in ("x_um", "y_um"):
            assert true[dof] < 0.01, true
            assert abs(measured[dof] - getattr(virtual.mean_abs_error, dof)) < 0.02, measured
        measured_gamma.append(measured["gamma_urad"])
    # The paper's closed-loop γ, judged on both runs' 22 points: over 11 points the noise
    # (± 0.025 µrad, the bound 2.6 of those) put a run over 1.6x the paper's in some full
    # suites on this 2-core machine (0.177, 0.181, 0.190; under such load the truth stays
    # at 0.02-0.04); over 22 points the bound is 3.6 of theirs.
    assert sum(measured_gamma) / len(measured_gamma) < 1.6 * paper_gamma, measured_gamma
