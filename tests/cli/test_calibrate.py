"""``microstage experiment calibrate``: designs and models on the sim, ``--from`` CSV and
HDF5 giving the same fit as in memory, ``--save-model`` JSON, and one-line errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from server.cli import main
from server.cli.calibration_data import COLUMNS
from sim.calibration import calibrate, holdout_points, random_design, sweep_design
from sim.engine_kernel import KernelSession
from sim.experiments.calibrate import measure
from sim.models import model_from_dict
from sim.plant import DEFAULT_STROKE
from sim.types import POSE_FIELDS

POSE_KEYS = set(POSE_FIELDS)
QUICK = ["--readings", "3", "--n-holdout", "10", "--n", "2"]


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(["experiment", "calibrate", *argv, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def _error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["experiment", "calibrate", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    return err


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    """Pairs measured on the simulated stage: a random design and held-out points."""
    stage = KernelSession(seed=3)
    l_fit, pose_fit = measure(stage, random_design(DEFAULT_STROKE, 40, 5), readings=5)
    l_out, pose_out = measure(stage, holdout_points(DEFAULT_STROKE, 15, 6), readings=5)
    return {"l_fit": l_fit, "pose_fit": pose_fit, "l_out": l_out, "pose_out": pose_out}


def _write_csv(path: Path, l_um: np.ndarray, pose: np.ndarray) -> Path:
    with path.open("w", newline="") as f:
        f.write("# recorded on the simulated stage\n")
        w = csv.writer(f)
        w.writerow(["t_s", *COLUMNS])  # an extra column is ignored
        for i, row in enumerate(np.hstack([l_um, pose])):
            w.writerow([0.1 * i, *(repr(float(v)) for v in row)])
    return path


def _write_h5(path: Path, l_um: np.ndarray, pose: np.ndarray, group: str = "trace") -> Path:
    with h5py.File(path, "a") as f:
        g = f.require_group(group)
        for name, col in zip(COLUMNS, np.hstack([l_um, pose]).T, strict=True):
            g[name] = col
        f.require_group("meta").attrs["kind"] = "calibrate"
    return path


def test_sim_json_shape(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, "--repeats", "1", *QUICK)
    assert out["source"] == "sim"
    assert out["design"] == "sweeps"
    assert set(out["validation"]) == {"eq5", "identified"}
    assert all(set(v) == POSE_KEYS for v in out["validation"].values())
    assert out["n_holdout"] == 10
    fit = out["fit"]
    assert fit["model"]["kind"] == "linear"
    assert fit["terms"] == ["l1", "l2", "l3"]
    assert np.shape(fit["coefficients"]) == np.shape(fit["stderr"]) == (3, 3)
    assert set(fit["residual_rms"]) == POSE_KEYS
    assert set(out["open_loop"]) == {"eq5", "identified"}
    assert out["open_loop"]["eq5"]["n_points"] == 2
    assert out["paper_open_loop"] == {"x_um": 0.15, "y_um": 0.1, "gamma_urad": 5.48}


def test_random_quadratic_halves_eq5_and_saves_the_model(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    saved = tmp_path / "model.json"
    out = _json(
        capsys, "--design", "random", "--model", "quadratic", "--readings", "5",
        "--n", "2", "--save-model", str(saved),
    )  # fmt: skip
    v = out["validation"]
    assert all(v["identified"][f] < 0.5 * v["eq5"][f] for f in POSE_FIELDS)
    model = model_from_dict(json.loads(saved.read_text()))
    assert model.to_dict() == out["fit"]["model"]


def test_text_shows_the_fit_beside_eq5_and_the_validation(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["experiment", "calibrate", "--design", "random", "--model", "quadratic", *QUICK]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "quadratic model fitted to 60 points (random design, sim)" in text
    assert "eq. 5" in text
    assert "l2*l3" in text
    assert "Held-out open-loop mean |error| (10 points)" in text
    assert "identified / eq. 5" in text
    assert "5.4800" in text  # the paper's open-loop γ beside ours


def test_from_csv_fits_exactly_what_was_recorded(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, recorded: dict[str, np.ndarray]
) -> None:
    fit_csv = _write_csv(tmp_path / "fit.csv", recorded["l_fit"], recorded["pose_fit"])
    out_csv = _write_csv(tmp_path / "out.csv", recorded["l_out"], recorded["pose_out"])
    out = _json(
        capsys, "--from", str(fit_csv), "--holdout-from", str(out_csv), "--model", "quadratic"
    )
    ref = calibrate(
        recorded["l_fit"], recorded["pose_fit"], recorded["l_out"], recorded["pose_out"],
        "quadratic",
    )  # fmt: skip
    assert out["source"] == "file"
    assert_allclose(out["fit"]["coefficients"], ref.fit.coefficients, rtol=1e-12)
    for name, err in ref.validation.items():
        assert out["validation"][name] == pytest.approx(err, rel=1e-12)
    assert out["n_holdout"] == 15


def test_from_hdf5_matches_csv_and_finds_its_group(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, recorded: dict[str, np.ndarray]
) -> None:
    l_um, pose = recorded["l_fit"], recorded["pose_fit"]
    h5 = _write_h5(tmp_path / "run.h5", l_um, pose)
    from_h5 = _json(capsys, "--from", str(h5), "--holdout-fraction", "0.2", "--seed", "4")
    from_csv = _json(
        capsys, "--from", str(_write_csv(tmp_path / "run.csv", l_um, pose)),
        "--holdout-fraction", "0.2", "--seed", "4",
    )  # fmt: skip
    assert from_h5["fit"] == from_csv["fit"]
    assert from_h5["validation"] == from_csv["validation"]
    assert from_h5["n_holdout"] == 8
    assert from_h5["fit"]["n_points"] == 32
    # a second group with the columns makes the choice ambiguous until --group names one
    _write_h5(h5, l_um[:20], pose[:20], group="runs/2")
    assert "give --group" in _error(capsys, "--from", str(h5))
    assert _json(capsys, "--from", str(h5), "--group", "runs/2")["fit"]["n_points"] == 15


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("l1_um,l2_um,x_um,y_um\n1,2,3,4\n", "missing CSV column(s) l3_um, gamma_urad"),
        (",".join(COLUMNS) + "\n1,2,3,4,5,six\n", "line 2: gamma_urad is not a number: 'six'"),
        (",".join(COLUMNS) + "\n1,2,3,4,5,nan\n", "line 2: gamma_urad must be a finite number"),
        (",".join(COLUMNS) + "\n1,2,3,4,5\n", "line 2: gamma_urad is missing"),
        ("# a comment\n" + ",".join(COLUMNS) + "\n# another\n1,2,3,x,5,6\n", "line 4: x_um"),
        (",".join(COLUMNS) + "\n", "has no data rows"),
    ],
)
def test_bad_csv_is_one_line_naming_the_problem(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, content: str, message: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    err = _error(capsys, "--from", str(path))
    assert message in err
    assert str(path) in err


def test_bad_hdf5_and_missing_files(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    h5 = tmp_path / "partial.h5"
    with h5py.File(h5, "w") as f:
        f["trace/l1_um"] = np.zeros(3)
    assert "no group holds all of" in _error(capsys, "--from", str(h5))
    assert "no group 'nope'" in _error(capsys, "--from", str(h5), "--group", "nope")
    assert "lacks dataset(s) l2_um" in _error(capsys, "--from", str(h5), "--group", "trace")
    assert "cannot read" in _error(capsys, "--from", str(tmp_path / "absent.csv"))
    binary = tmp_path / "noise.bin"
    binary.write_bytes(bytes(range(256)))
    assert "neither UTF-8 CSV nor HDF5" in _error(capsys, "--from", str(binary))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--step-um", "0"], "--step-um"),
        (["--readings", "0"], "at least 1"),
        (["--holdout-from", "x.csv"], "--holdout-from needs --from"),
        (["--model", "quadratic", "--readings", "1"], "use the random design"),
        (["--design", "random", "--n-design", "5"], "random design points"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    assert message in _error(capsys, *argv)


def test_group_on_a_csv_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, recorded: dict[str, np.ndarray]
) -> None:
    path = _write_csv(tmp_path / "a.csv", recorded["l_fit"], recorded["pose_fit"])
    assert "not an HDF5 file" in _error(capsys, "--from", str(path), "--group", "g")


def test_sweep_design_from_a_file_cannot_fit_the_quadratic(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    stage = KernelSession(seed=1)
    l_um, pose = measure(stage, sweep_design(DEFAULT_STROKE, 2.0, 1), readings=2)
    path = _write_csv(tmp_path / "sweeps.csv", l_um, pose)
    assert "use the random design" in _error(capsys, "--from", str(path), "--model", "quadratic")
