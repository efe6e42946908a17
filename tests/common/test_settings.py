"""Settings: environment and flags, bounds checked at start-up, typos reported."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from pydantic import ValidationError

from server.cli import serve
from server.common.settings import Settings, unknown_environment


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
     {"clock": "sundial"}, {"seed": -1}, {"colour": "red"}],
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


def test_a_backend_option_missing_or_invalid_is_named_before_anything_starts(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert serve.main(_args("--stage", "gcs")) == 2
    assert "--gcs-address (MICROSTAGE_GCS_ADDRESS)" in capsys.readouterr().err
    assert serve.main(_args("--stage", "gcs", "--gcs-address", "host:notaport")) == 2
    assert "--gcs-address" in capsys.readouterr().err


def test_backend_flags_reach_its_options_and_only_its(monkeypatch: pytest.MonkeyPatch) -> None:
    s = serve.settings_from(_args("--stage", "gcs", "--gcs-address", "10.0.0.7:50001",
                                  "--gcs-probe-channels", "4", "5", "7"))  # fmt: skip
    assert s.stage_options == {"address": "10.0.0.7:50001", "probe_channels": (4, 5, 7)}
    with pytest.raises(ValueError, match="--gcs-address is an option of the gcs stage"):
        serve.settings_from(_args("--gcs-address", "10.0.0.7:50001"))  # the sim stage
    monkeypatch.setenv("MICROSTAGE_STAGE", "gcs")  # the stage named in the environment
    s = serve.settings_from(_args("--gcs-address", "10.0.0.7:50001"))
    assert (s.stage, s.stage_options["address"]) == ("gcs", "10.0.0.7:50001")


def test_backend_options_in_the_environment_are_not_typos() -> None:
    from server.stage_process.backends import registry

    env = {"MICROSTAGE_GCS_ADDRESS": "h:1", "MICROSTAGE_GCS_TIMEOUT": "1"}
    assert unknown_environment(env, registry.known_variables()) == ["MICROSTAGE_GCS_TIMEOUT"]
