"""``microstage experiment ablation``: JSON shape, text beside the paper, bad flags."""

from __future__ import annotations

import json

import pytest

from server.cli import main
from sim.experiments.ablation import TERMS


def test_json_shape_and_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "ablation", "--seeds", "1", "--n", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = {t.name for t in TERMS}
    assert set(out["tables"]) == (
        {"baseline", "all_off"} | {f"no_{n}" for n in names} | {f"only_{n}" for n in names}
    )
    assert set(out["attribution"]) == {"open", "closed"}
    assert set(out["terms"]) == names
    assert out["seeds"] == [1]
    assert main(["experiment", "ablation", "--seeds", "1", "--n", "3"]) == 0
    text = capsys.readouterr().out
    assert "no_rotation_coupling" in text
    assert "Sized to the paper's numbers:" in text
    assert "5.4800" in text  # the paper's open-loop γ


@pytest.mark.parametrize(
    ("argv", "message"), [(["--seeds", "0"], "--seeds"), (["--n", "0"], "--n")]
)
def test_bad_flags(capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    assert main(["experiment", "ablation", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1
