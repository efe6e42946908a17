"""Browser tests: Debian's Chromium through Playwright, the whole app on a real uvicorn.

Chromium is never downloaded (no ``playwright install``): the tests drive
``/usr/bin/chromium`` (``make browser`` installs it). Without it they skip, saying why,
except under ``CI=true`` where a missing browser fails them. WebGL runs on SwiftShader.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from browser_console import CHROMIUM, CHROMIUM_ARGS, Console, open_console, require_chromium
from playwright.sync_api import expect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread

# The 3D view renders on SwiftShader in the page's own process: on a loaded machine the
# page's scripts can lag by seconds, which is slow, not wrong.
expect.set_options(timeout=15_000)


@pytest.fixture(scope="session")
def playwright_driver() -> Iterator[Any]:
    """The one Playwright of the session: a second sync_playwright() inside it cannot start."""
    require_chromium()
    from playwright.sync_api import sync_playwright  # after the check: a clear skip first

    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="session")
def browser(playwright_driver: Any) -> Iterator[Any]:
    b = playwright_driver.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
    )
    yield b
    b.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The console on the simulated stage, wall clock, with the 3D view."""
    require_chromium()
    settings = Settings(data_dir=tmp_path_factory.mktemp("web"))
    with serve_in_thread(create_app(settings)) as url:
        yield url


@pytest.fixture
def console(browser: Any, live: str, request: pytest.FixtureRequest) -> Iterator[Console]:
    """The page; with its 3D view hidden for a test marked ``without_3d_view``."""
    view3d = request.node.get_closest_marker("without_3d_view") is None
    c = open_console(browser, live, view3d=view3d)
    yield c
    c.page.context.close()
