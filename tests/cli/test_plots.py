"""Every experiment that draws writes a real image, and an unwritable path is a clear error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_random_points_draws_figure7_and_table2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    png = tmp_path / "fig7.png"
    args = ["experiment", "random-points", "--n", "3", "--json", "--plot", str(png)]
    assert main(args) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["plot"] == str(png)
    data = png.read_bytes()
    assert data[:8] == PNG_MAGIC
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (1210, 550)  # 11 x 5 in at 110 dpi


@pytest.mark.parametrize(
    "args",
    [
        ["random-points", "--n", "2"],
        ["sweep", "--pzt", "1", "--models-only"],
        ["step", "--pzt", "1", "--um", "2", "--duration-s", "0.05"],
        ["bode", "--n", "20", "--no-check"],
    ],
)
def test_unwritable_figure_path_exits_2_naming_it(
    args: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    target = tmp_path / "missing-dir" / "f.png"
    assert main(["experiment", *args, "--plot", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "cannot write" in err[0]
    assert str(target) in err[0]


def test_bode_draws_the_servo_loop_and_reports_each_servo(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    png = tmp_path / "bode.png"
    args = ["experiment", "bode", "--n", "40", "--json", "--plot", str(png)]
    assert main(args) == 0
    result = json.loads(capsys.readouterr().out)
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert [c["notch_hz"] for c in result["curves"]] == [1400.0, 0.0, 0.0]
    n_f = len(result["f_hz"])
    assert n_f == 40 + len(result["modes_hz"])  # the modes sampled exactly
    for c in result["curves"]:
        assert set(c["pose_db"]) == {"x_um", "y_um", "gamma_urad"}
        assert len(c["pose_db"]["x_um"]) == n_f
        assert c["stable"]
        assert c["gain_margin"] > 1.0
    assert len(result["check"]) == 7
    for p in result["check"]:
        assert abs(p["kernel_db"] - p["linear_db"]) < 0.1


def test_bode_text_names_gain_margin_and_the_check(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "bode", "--n", "30"]) == 0
    text = capsys.readouterr().out
    assert "gain margin" in text
    assert "no notch" in text
    assert "kernel dB" in text
