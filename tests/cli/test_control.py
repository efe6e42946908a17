"""``microstage experiment random-points|step``: JSON shapes, text, bad flags (calibrate:
``test_cli_calibrate.py``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from server.cli import main
from sim.types import POSE_FIELDS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
POSE_KEYS = set(POSE_FIELDS)


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert main(["experiment", *argv, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_random_points_json_shape(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(capsys, "random-points", "--n", "3", "--seed", "2", "--settle-s", "0.2")
    assert set(out) == {"seed", "n", "simulated_s", "wall_s", "loops"}
    assert (out["seed"], out["n"]) == (2, 3)
    assert set(out["loops"]) == {"open", "closed"}
    for loop in out["loops"].values():
        assert set(loop) == {"points", "mean_abs_error", "mean_true_abs_error"}
        assert set(loop["mean_abs_error"]) == POSE_KEYS
        assert len(loop["points"]) == 3
        for p in loop["points"]:
            assert set(p) == {"desired", "measured", "true", "abs_error"}
            assert all(set(v) == POSE_KEYS for v in p.values())
            assert p["abs_error"]["x_um"] == pytest.approx(
                abs(p["measured"]["x_um"] - p["desired"]["x_um"])
            )
    assert out["simulated_s"] == pytest.approx(3 * 0.2 * 2)
    assert out["wall_s"] > 0


def test_random_points_text_sits_beside_table3(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "random-points", "--n", "2", "--loop", "closed"]) == 0
    text = capsys.readouterr().out
    assert "Table III" in text
    assert "closed paper" in text
    assert "open paper" not in text
    assert "0.11" in text  # the paper's closed-loop γ beside ours


def test_step_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "step.png"
    out = _json(
        capsys, "step", "--pzt", "1", "--um", "5", "--duration-s", "0.1", "--plot", str(png)
    )
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert (out["pzt"], out["um"]) == (1, 5.0)
    assert set(out["loops"]) == {"open", "closed"}
    for loop in out["loops"].values():
        assert {"settling_s", "overshoot_percent", "final_error", "on_target_s", "trace"} <= set(
            loop
        )
        assert len(loop["trace"]["t_s"]) == 1000  # 0.1 s at the 10 kHz servo rate


def test_step_text_pose_step(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["experiment", "step", "--gamma-urad", "-200", "--loop", "open", "--duration-s", "0.05"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "settling ms" in text
    assert "closed" not in text.split("\n", 2)[2].split("Settling")[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["step", "--pzt", "1"], "--pzt needs --um"),
        (["step"], "give --pzt"),
        (["step", "--pzt", "2", "--um", "1", "--x-um", "1"], "not both"),
        (["step", "--gamma-urad", "-900"], "unreachable"),
        (["random-points", "--n", "0"], "--n must be at least 1"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    assert main(["experiment", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1
