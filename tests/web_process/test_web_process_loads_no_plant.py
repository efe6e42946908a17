"""The real web process of ``microstage serve`` loads nothing of the plant: no compiled
kernel, no numba or llvmlite, no SciPy (read from the process's own memory maps)."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.console_fixtures import serve_console

pytestmark = pytest.mark.slow
# Package directories (numpy's own OpenBLAS is named libscipy_openblas: not SciPy).
FORBIDDEN = ("plant_kernel", "/numba/", "/llvmlite/", "/scipy/")


def _maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def test_the_web_process_maps_no_plant_kernel_and_no_numba(tmp_path: Path) -> None:
    with serve_console(tmp_path / "data") as console:
        health = httpx.get(f"{console.url}/api/health", timeout=2).json()
        url = console.url
        web = health["processes"]["web"]["pid"]
        stage = health["processes"]["stage"]["pid"]
        # A move has run through both: whatever either loads on demand is loaded now.
        pose = {"x_um": 1.0, "y_um": 0.0, "gamma_urad": -300.0, "wait": True}
        moved = httpx.post(f"{url}/api/move", timeout=10, json=pose)
        assert moved.status_code == 200, moved.text
        web_maps, stage_maps = _maps(web), _maps(stage)
        # The check sees a compiled plant where there is one: the stage process has it.
        assert "plant_kernel" in stage_maps or "/numba/" in stage_maps
        found = [name for name in FORBIDDEN if name in web_maps]
        assert not found, f"the web process (pid {web}) maps {found}"
