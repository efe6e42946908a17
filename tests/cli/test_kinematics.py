"""``microstage experiment workspace|table1|sweep``: JSON, text beside the paper, bad flags."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from numpy.testing import assert_allclose

from server.cli import main
from sim import paper
from sim.experiments.table1 import table1
from sim.experiments.workspace import workspace

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(["experiment", *argv, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def _text(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["experiment", *argv]) == 0
    return capsys.readouterr().out


def test_workspace_json_is_the_sim_result(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, "workspace", "--stroke-um", "10")
    assert out == workspace(10.0).to_dict()
    assert set(out) == {"stroke_um", "jacobian", "x_um", "y_um", "gamma_urad"}
    assert out["jacobian"] == "experimental"


def test_workspace_theoretical_and_min_stroke(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(
        capsys,
        "workspace",
        "--stroke-um",
        "8",
        "--stroke-min-um",
        "-2",
        "--jacobian",
        "theoretical",
    )
    assert out["stroke_um"] == [-2.0, 8.0]
    assert out == workspace(8.0, -2.0, "theoretical").to_dict()


def test_workspace_text_shows_the_papers_quote(capsys: pytest.CaptureFixture[str]) -> None:
    text = _text(capsys, "workspace")
    assert "±14" in text
    assert "±13" in text
    assert f"{paper.QUOTED_WORKSPACE_GAMMA_URAD:g}" in text
    assert "-764.81" in text
    assert "0 … 10.00 µm" in text


def test_table1_json_rows(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, "table1", "--stroke-um", "12")
    assert out == table1(12.0).to_dict()
    assert [r["pzt"] for r in out["rows"]] == [1, 2, 3]
    assert_allclose([r["dgamma_urad"] for r in out["rows"]], 2.20, atol=0.005)


def test_table1_text_has_paper_values_beside_ours(capsys: pytest.CaptureFixture[str]) -> None:
    text = _text(capsys, "table1", "--linear", "eq3")
    for pzt, (dx, dy, _) in paper.TABLE1_MAX_DIFF.items():
        row = next(line for line in text.splitlines() if line.startswith(str(pzt)))
        assert f"{dx:.2f}" in row
        assert f"{dy:.2f}" in row
    assert "linear model: eq3" in text


def test_sweep_json_curves(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, "sweep", "--pzt", "2")
    assert out["pzt"] == 2
    assert out["l_um"] == [float(i) for i in range(11)]
    names = [c["name"] for c in out["curves"]]
    assert names == ["nonlinear", "linear_eq3", "simulated_measured", "calibrated"]
    eq3 = out["curves"][1]
    assert_allclose(eq3["x_um"][10], 10.0 * paper.JACOBIAN_THEORETICAL[0, 1])


def test_sweep_text_has_a_row_per_step(capsys: pytest.CaptureFixture[str]) -> None:
    text = _text(capsys, "sweep", "--pzt", "3", "--stroke-um", "4")
    rows = [line for line in text.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 5
    assert "max |linear_eq3 − nonlinear|" in text


def test_sweep_plot_writes_a_png(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    target = tmp_path / "figure5.png"
    assert main(["experiment", "sweep", "--pzt", "1", "--plot", str(target)]) == 0
    data = target.read_bytes()
    assert data.startswith(PNG_MAGIC)
    assert len(data) > 20_000  # four panels of lines, not an empty canvas
    assert "Figure 5" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["workspace", "--stroke-um", "nan"], "finite"),
        (["workspace", "--stroke-um", "inf"], "finite"),
        (["workspace", "--stroke-um", "0"], "max_um > min_um"),
        (["workspace", "--stroke-um", "5", "--stroke-min-um", "5"], "max_um > min_um"),
        (["table1", "--stroke-um", "nan"], "finite"),
        (["table1", "--stroke-um", "-3"], "stroke_um > 0"),
        (["table1", "--step-um", "0"], "step_um > 0"),
        (["sweep", "--pzt", "4"], "pzt must be 1, 2 or 3"),
        (["sweep", "--pzt", "0"], "pzt must be 1, 2 or 3"),
        (["sweep", "--stroke-um=-inf"], "finite"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], fragment: str
) -> None:
    assert main(["experiment", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert fragment in lines[0]
    assert lines[0].startswith(f"microstage experiment {argv[0]}: error:")


def test_plot_into_a_missing_directory_exits_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    target = tmp_path / "no" / "such" / "dir.png"
    assert main(["experiment", "sweep", "--plot", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "cannot write" in err[0]


def test_plot_without_matplotlib_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    # None in sys.modules makes the import fail as if the package were absent.
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(SystemExit, match=r"microstage-console\[plot\]"):
        main(["experiment", "sweep", "--plot", str(tmp_path / "f.png")])
    assert not (tmp_path / "f.png").exists()


def _run_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    code = "import sys; from server.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60, check=False
    )


def test_cli_as_a_process() -> None:
    ok = _run_cli("experiment", "table1", "--json")
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout) == table1().to_dict()
    bad = _run_cli("experiment", "sweep", "--pzt", "7")
    assert bad.returncode == 2
    assert bad.stdout == ""
    assert "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines() == [
        "microstage experiment sweep: error: pzt must be 1, 2 or 3, got 7"
    ]
