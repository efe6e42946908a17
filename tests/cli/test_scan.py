"""``microstage experiment scan``: the JSON (summary and lines), text, refusals, a table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from server.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
LINE_KEYS = {"line", "direction", "samples", "rms_true_um", "peak_true_um", "rms_measured_um",
             "peak_measured_um"}  # fmt: skip


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(["experiment", "scan", *argv, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_scan_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "scan.png"
    argv = ["--pattern", "raster", "--size-um", "10", "10", "--lines", "4", "--line-rate-hz",
            "10", "--loop", "closed", "--feedforward", "--plot", str(png)]  # fmt: skip
    out = _json(capsys, *argv)
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert (out["loop"], out["feedforward"]) == ("closed", True)
    assert out["verification"]["ok"] is True
    assert len(out["lines"]) == 4
    assert all(set(m) >= LINE_KEYS for m in out["lines"])
    assert out["summary"]["lines"] == 4
    assert out["summary"]["rms_true_um"] < 0.05
    assert out["spec"]["size_um"] == [10.0, 10.0]


def test_scan_text_lists_every_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "scan", "--pattern", "snake", "--lines", "3", "--feedforward"]) == 0
    text = capsys.readouterr().out
    assert "snake" in text
    assert "verification: ok" in text
    assert "backward" in text
    assert "worst line RMS" in text


def test_a_refused_scan_says_why(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "scan", "--lines", "100", "--line-rate-hz", "2000"]) == 2
    err = capsys.readouterr().err
    assert "scan refused" in err
    assert "cannot follow" in err
    assert "times slower" in err


def test_verify_only_reports_the_limits(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, "--lines", "10", "--center-um", "9", "0", "--feedforward",
                "--verify-only")  # fmt: skip
    v = out["verification"]
    assert v["ok"] is False
    assert v["time_scale"] is None
    assert "workspace" in {x["limit"] for x in v["violations"]}
    assert all(x["where"]["kind"] for x in v["violations"])


def test_a_table_of_points(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    table = tmp_path / "points.csv"
    table.write_text("x_um,y_um\n0,0\n1,0\n1,1\n", encoding="utf-8")
    out = _json(capsys, "--pattern", "points", "--points", str(table), "--center-um", "0.5",
                "0.9", "--line-rate-hz", "5", "--loop", "open")  # fmt: skip
    assert [m["line"] for m in out["lines"]] == [0, 1, 2]
    assert all(m["direction"] is None for m in out["lines"])


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--pattern", "points"], "needs --points"),
        (["--lines", "0"], "lines must be in"),
        (["--pattern", "lissajous", "--lines", "7"], "even number of lines"),
    ],
)
def test_bad_flags_are_refused(
    capsys: pytest.CaptureFixture[str], argv: list[str], match: str
) -> None:
    assert main(["experiment", "scan", *argv]) == 2
    assert match in capsys.readouterr().err
