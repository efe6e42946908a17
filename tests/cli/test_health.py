"""``microstage health`` against a real server: alive, guarded-but-alive, and absent."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import SecretStr

from server.cli import main
from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import free_port, serve_in_thread


def test_health_of_a_live_console(live_url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["health", "--url", live_url]) == 0
    out = capsys.readouterr().out
    assert "HTTP 200" in out
    assert '"ok"' in out


def test_guarded_console_counts_as_alive_and_token_is_used(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = Settings(data_dir=tmp_path, view3d=False, realtime=False, token=SecretStr("t0k"))
    with serve_in_thread(create_app(settings)) as url:
        monkeypatch.delenv("MICROSTAGE_TOKEN", raising=False)
        assert main(["health", "--url", url]) == 0
        assert "HTTP 401" in capsys.readouterr().out
        monkeypatch.setenv("MICROSTAGE_TOKEN", "t0k")
        assert main(["health", "--url", url]) == 0
        assert "HTTP 200" in capsys.readouterr().out


def test_no_console_is_unhealthy(capsys: pytest.CaptureFixture[str]) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    assert main(["health", "--url", url, "--timeout-s", "1"]) == 1
    assert "no answer" in capsys.readouterr().err


def test_bad_timeout_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["health", "--timeout-s", "0"]) == 2
    assert "timeout" in capsys.readouterr().err
