"""The browser tests skip without Chromium, saying how to get it, but fail under CI=true."""

from __future__ import annotations

from pathlib import Path

import pytest
from browser_console import require_chromium


def test_missing_browser_skips_with_the_remedy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="make browser"):
        require_chromium(tmp_path / "chromium")


def test_missing_browser_fails_under_ci(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI requires the browser tests"):
        require_chromium(tmp_path / "chromium")


def test_present_executable_passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "true")
    exe = tmp_path / "chromium"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    require_chromium(exe)
