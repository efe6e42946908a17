"""With an access token the page, its websocket and the proxied 3D view all work once the
URL with the token is opened, and nothing is served without it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from browser_console import VIEWPORT, Console, require_chromium
from playwright.sync_api import expect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread

pytestmark = pytest.mark.browser
TOKEN = "browser-token-1234"


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    require_chromium()
    data: Path = tmp_path_factory.mktemp("guarded")
    settings = Settings(data_dir=data, token=TOKEN)  # type: ignore[arg-type]
    with serve_in_thread(create_app(settings)) as url:
        yield url


def test_token_url_opens_everything_and_nothing_without_it(browser: Any, guarded: str) -> None:
    stranger = browser.new_context(viewport=VIEWPORT)
    response = stranger.new_page().goto(guarded + "/")
    assert response is not None
    assert response.status == 401
    stranger.close()

    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    c = Console(page, guarded)
    page.goto(f"{guarded}/?token={TOKEN}")
    expect(page.get_by_role("status", name="Connection")).to_have_text("connected")
    frame = page.frame_locator("#view3d")
    expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=20_000)
    # The REST calls ride on the cookie set by the first page load.
    page.get_by_role("switch", name="End-effector closed loop").click()
    expect(page.get_by_role("switch", name="End-effector closed loop")).to_have_attribute(
        "aria-checked", "true"
    )
    assert c.errors == []
    context.close()
