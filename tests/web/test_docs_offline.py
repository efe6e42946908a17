"""The API docs render in a browser with no internet (this machine has none): Swagger UI
loads from the server itself and lists the API's operations."""

from __future__ import annotations

from typing import Any

from browser_console import SCREENSHOTS, screenshots_wanted
from playwright.sync_api import expect


def test_swagger_ui_renders_offline(browser: Any, live: str) -> None:
    context = browser.new_context()
    page = context.new_page()
    outside: list[str] = []
    page.on("request", lambda r: None if r.url.startswith(live) else outside.append(r.url))
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(f"{live}/docs")
        expect(page.locator(".opblock-summary-path", has_text="/api/move").first).to_be_visible()
        expect(page.locator(".opblock-summary-path", has_text="/api/state").first).to_be_visible()
        if screenshots_wanted():
            SCREENSHOTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SCREENSHOTS / "docs.png"))
    finally:
        context.close()
    assert outside == []
    assert errors == []
