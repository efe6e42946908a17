"""Settings: environment and flags, bounds checked at start-up, typos reported."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from pydantic import ValidationError

from server.cli import serve
from server.settings import Settings, unknown_environment


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    return parser.parse_args(argv)


def test_environment_then_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MICROSTAGE_PORT", "9001")
    monkeypatch.setenv("MICROSTAGE_LOOP_HZ", "2000")
    s = serve.settings_from(_args("--loop-hz", "500", "--data-dir", "/tmp/x", "--no-3d"))
    assert s.port == 9001
    assert s.loop_hz == 500.0
    assert s.data_dir == Path("/tmp/x")
    assert s.view3d is False
    assert s.token is None


def test_off_loopback_gets_a_token() -> None:
    s = serve.settings_from(_args("--host", "0.0.0.0"))
    assert s.token_value()


@pytest.mark.parametrize(
    "bad",
    [{"port": 0}, {"port": 70000}, {"loop_hz": 0}, {"loop_hz": -1}, {"ws_hz": 1000},
     {"stage": "gcs"}, {"clock": "sundial"}, {"seed": -1}, {"colour": "red"}],
)  # fmt: skip
def test_bounds_are_checked(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        Settings(**bad)  # type: ignore[arg-type]


def test_typos_in_the_environment_are_reported() -> None:
    env = {"MICROSTAGE_PORTT": "1", "MICROSTAGE_PORT": "1", "microstage_seed": "2", "HOME": "/"}
    assert unknown_environment(env) == ["MICROSTAGE_PORTT"]


def test_serve_refuses_a_typo(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MICROSTAGE_LOOPHZ", "1000")
    assert serve.main(_args()) == 2
