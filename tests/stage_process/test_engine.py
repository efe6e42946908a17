"""The one experiment engine: every protocol on the simulator (through the API, the
virtual clock) and over TCP on the GCS emulator (through the CLI, real time)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.cli import main
from sim import paper
from tests.console_fixtures import wait_run_finished
from tests.gcs.fixtures import running_emulator

FIELDS = ("x_um", "y_um", "gamma_urad")


def _run(client: TestClient, **body: Any) -> dict[str, Any]:
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    done = wait_run_finished(client, r.json()["id"])
    assert done["status"] == "completed", done["message"]
    assert done["params"]["kind"] == body["kind"]
    return done


def test_sweep_run_measures_one_pzt_in_open_loop(client: TestClient) -> None:
    done = _run(client, kind="sweep", pzt=2, stroke_um=4.0, step_um=2.0, readings=3)
    res = done["result"]
    assert res["target_um"] == [0.0, 2.0, 4.0]
    assert [p["loop"] for p in done["points"]] == ["sweep"] * 3
    l_um = np.array(res["l_um"])
    assert np.allclose(l_um[:, 1], [0.0, 2.0, 4.0], atol=0.05)  # the gauge follows the target
    assert np.allclose(l_um[:, [0, 2]], 0.0, atol=0.05)
    # the probes see eq. 5's column for PZT 2, within the plant's open-loop error
    measured = np.array([[p[f] for f in FIELDS] for p in res["measured"]])
    expected = np.outer([0.0, 2.0, 4.0], paper.JACOBIAN_EXPERIMENTAL[:, 1])
    assert np.allclose(measured[:, :2], expected[:, :2], atol=0.3)


def test_step_run_reports_metrics_per_loop(client: TestClient) -> None:
    desired = dict(zip(FIELDS, (3.0 * paper.JACOBIAN_EXPERIMENTAL[:, 0]).tolist(), strict=True))
    done = _run(client, kind="step", desired=desired, loop="closed", duration_s=0.3)
    loop = done["result"]["loops"]["closed"]
    assert loop["on_target_s"] is not None
    assert abs(loop["final_error"]["x_um"]) < 0.1  # about the on-target tolerance
    assert 0 < loop["settling_s"]["x_um"] < 0.3
    # The same figures as `experiment step --json`: the step commanded, and overshoot on
    # the truth and on the probes.
    assert loop["commanded_step"] == pytest.approx(desired, abs=1e-9)
    assert loop["stepped"] == {"x_um": True, "y_um": True, "gamma_urad": True}
    for f in FIELDS:  # the excursion in the DOF's unit is that % of the step
        percent, excursion = loop["overshoot_percent"][f], loop["overshoot"][f]
        assert excursion == pytest.approx(percent / 100 * abs(desired[f]), rel=1e-9, abs=1e-12)
    trace = client.get(f"/api/runs/{done['id']}/trace.h5")
    assert trace.status_code == 200


def test_calibrate_run_stores_a_fit_with_its_held_out_validation(client: TestClient) -> None:
    done = _run(client, kind="calibrate", design="random", model="linear", n_design=15,
                readings=2, n_holdout=4, seed=3)  # fmt: skip
    res = done["result"]
    assert res["fit"]["model"]["kind"] == "linear"
    assert res["fit"]["n_points"] == 15
    assert set(res["validation"]) == {"eq5", "identified"}
    assert res["n_holdout"] == 4
    jac = np.array(res["fit"]["model"]["jacobian"])
    assert np.allclose(jac, paper.JACOBIAN_EXPERIMENTAL, rtol=0.2, atol=2.0)
    assert [p["loop"] for p in done["points"]] == ["design"] * 15 + ["holdout"] * 4


@pytest.mark.parametrize(
    ("body", "status", "reason"),
    [
        ({"kind": "step"}, 422, "desired"),
        ({"kind": "random_points", "pzt": 2}, 422, "pzt"),
        ({"kind": "sweep", "pzt": 4}, 422, "less than or equal to 3"),
        ({"kind": "calibrate", "model": "quadratic"}, 409, "design random"),
        ({"kind": "dance"}, 422, "random_points"),
    ],
)
def test_bad_runs_are_refused(
    client: TestClient, body: dict[str, Any], status: int, reason: str
) -> None:
    r = client.post("/api/runs", json=body)
    assert r.status_code == status
    assert reason in r.text
    assert client.get("/api/runs").json() == []  # nothing was started


# --- over TCP, on the emulator ------------------------------------------------------


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(["experiment", *argv, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_every_protocol_runs_over_tcp_on_the_emulator(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with running_emulator(seed=1) as emu:
        gcs = ("--stage", "gcs", "--gcs-address", f"127.0.0.1:{emu.port}")
        rp = _cli(capsys, "random-points", *gcs, "--n", "2", "--loop", "closed",
                  "--settle-s", "0.3")  # fmt: skip
        assert rp["stage"] == "gcs"
        closed = rp["loops"]["closed"]
        assert len(closed["points"]) == 2
        assert closed["mean_abs_error"]["x_um"] < 0.2
        st = _cli(capsys, "step", *gcs, "--pzt", "1", "--um", "3", "--loop", "open",
                  "--duration-s", "0.2")  # fmt: skip
        assert st["stage"] == "gcs"
        assert len(st["loops"]["open"]["trace"]["t_s"]) > 10
        cal = _cli(capsys, "calibrate", *gcs, "--step-um", "5", "--repeats", "1",
                   "--readings", "3", "--n-holdout", "4")  # fmt: skip
        sw = _cli(capsys, "sweep", *gcs, "--step-um", "5")
    names = [c["name"] for c in sw["curves"]]
    assert names[-2:] == ["measured", "calibrated"]  # Figure 5's measured curve, over TCP
    measured = sw["curves"][-2]
    assert len(measured["x_um"]) == len(sw["l_um"]) == 3
    # PZT1 at 10 µm moves x by about J[0,0] * 10 (eq. 5): the emulated stage, not a model
    assert measured["x_um"][-1] == pytest.approx(10 * paper.JACOBIAN_EXPERIMENTAL[0, 0], abs=0.5)
    assert cal["source"] == "gcs"
    assert cal["fit"]["n_points"] == 15
    fitted = np.array(cal["fit"]["coefficients"])
    stderr = np.array(cal["fit"]["stderr"])
    # eq. 5 recovered over TCP: within a few standard errors (and 5 %) of the paper's J
    err = np.abs(fitted - paper.JACOBIAN_EXPERIMENTAL)
    assert np.all((err < 4 * stderr) | (err < 0.05 * np.abs(paper.JACOBIAN_EXPERIMENTAL)))


def test_gcs_needs_an_address(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "random-points", "--stage", "gcs"]) == 2
    assert "--gcs-address" in capsys.readouterr().err
