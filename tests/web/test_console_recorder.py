"""The "last move" plot and the recorder view, against the recorder API's shapes.

The recorder lives in the stage process. Until a server has it, the
panel says "recorder not available"; the plot is tested on a synthetic trace served in
the recorder's shape, and on the real one when the server offers it.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from browser_console import Console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser

TRACE_PATH = "/api/moves/{move_id}/trace"
ZETA = 0.6  # a second-order step: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 9.48 %
OMEGA_RAD_S = 2 * math.pi * 40.0
RATE_HZ = 1000.0


def _step(t_s: np.ndarray, size: float) -> np.ndarray:
    wd = OMEGA_RAD_S * math.sqrt(1 - ZETA**2)
    decay = np.exp(-ZETA * OMEGA_RAD_S * t_s)
    return size * (
        1 - decay * (np.cos(wd * t_s) + ZETA / math.sqrt(1 - ZETA**2) * np.sin(wd * t_s))
    )


# x and γ step, y holds: its step is inside the on-target window (as a pure x move's y).
STEPS = (("x_um", 2.0, 0.08), ("y_um", 0.0, 0.04), ("gamma_urad", 20.0, 0.45))
PROBE_NOISE = {"x_um": 0.3, "y_um": 0.012, "gamma_urad": 3.0}  # far above the true overshoot


def _trace(move_id: int) -> dict[str, Any]:
    """A second-order step in loop time (starting at 100 s): the probes' reading noisy, the
    true pose clean, as on the simulated stage."""
    t = np.arange(0.0, 0.25, 1 / RATE_HZ)
    rng = np.random.default_rng(5)
    cols: dict[str, list[float]] = {"t_s": list(100.0 + t)}
    for key, size, _ in STEPS:
        y = _step(t, size)
        # The held axis stands 0.3 µm off its setpoint, as open loop leaves it (the
        # Jacobian's error): it made no step, whatever setpoint minus start says.
        cols[f"setpoint_{key}"] = [size if size else 0.3] * len(t)
        cols[f"reference_{key}"] = list(size * (1 - np.exp(-t / 0.01)))
        cols[f"measured_{key}"] = list(y + rng.normal(0.0, PROBE_NOISE[key], len(t)))
        cols[f"true_{key}"] = list(y)
    return {"move_id": move_id, "rate_hz": RATE_HZ, "columns": cols}


def _expected(size: float, tolerance: float) -> tuple[float, float]:
    """Settle time (s) and overshoot (%) of the synthetic step, by their definitions: the
    band is the wider of the window and 2 % of the step made."""
    t = np.arange(0.0, 0.25, 1 / RATE_HZ)
    y = _step(t, size)
    final = y[-1]
    band = max(tolerance, 0.02 * abs(final - y[0]))
    outside = np.nonzero(np.abs(y - final) > band)[0]
    settle = t[outside[-1] + 1]
    over = 100 * (np.max(y * np.sign(size)) - final * np.sign(size)) / abs(final - y[0])
    return float(settle), float(over)


def _recorder_routes(page: Any) -> None:
    """Serve the recorder's shapes: its routes in the OpenAPI document, and a trace."""

    def openapi(route: Any) -> None:
        doc = route.fetch().json()
        doc["paths"][TRACE_PATH] = {"get": {}}
        route.fulfill(json=doc)

    def trace(route: Any) -> None:
        move_id = int(route.request.url.split("/")[-2])
        route.fulfill(body=json.dumps(_trace(move_id)), content_type="application/json")

    page.route("**/openapi.json", openapi)
    page.route("**/api/moves/*/trace", trace)


def _without_recorder(page: Any) -> None:
    """Serve the page an API without the recorder, as an older console would be."""

    def openapi(route: Any) -> None:
        doc = route.fetch().json()
        doc["paths"].pop(TRACE_PATH, None)
        doc["paths"].pop("/api/recorder", None)
        route.fulfill(json=doc)

    page.route("**/openapi.json", openapi)
    page.route(
        "**/api/recorder?*", lambda route: route.fulfill(status=404, json={"detail": "Not Found"})
    )


def test_without_the_recorder_the_panel_says_so(browser: Any, live: str) -> None:
    from browser_console import open_console

    c = open_console(browser, live, _without_recorder, view3d=False)
    try:
        expect(c.page.get_by_label("Last move note")).to_have_text(
            "recorder not available on this server"
        )
        c.page.get_by_role("button", name="Show recorder").click()
        expect(c.page.locator("#rec-status")).to_have_text("recorder not available on this server")
        assert c.errors == []  # probed through /openapi.json: no 404 in the console
    finally:
        c.page.context.close()


def test_last_move_plot_marks_settle_time_and_overshoot(browser: Any, live: str) -> None:
    """Figures from the true response, never the noisy probes; "—" for the axis that held;
    time from the move's command; units in every legend and axis."""
    from browser_console import open_console

    c = open_console(browser, live, _recorder_routes, view3d=False)
    try:
        r = c.api("POST", "/api/move", x_um=1.0, y_um=0.0, gamma_urad=-380.0, wait=True)
        move_id = r.json()["move_id"]
        page = c.page
        expect(page.locator("#move-info")).to_contain_text(f"move {move_id}, 250 samples at 1000")
        plots = page.get_by_label("Last move plot").locator(".plot")
        expect(plots).to_have_count(3)
        for i, (_, size, tol) in enumerate(STEPS):
            div = plots.nth(i)
            if size == 0.0:
                assert div.get_attribute("data-moved") == "false"
                assert div.get_attribute("data-overshoot-pct") == ""
                continue
            settle, over = _expected(size, tol)
            assert float(div.get_attribute("data-settle-s") or "nan") == pytest.approx(settle)
            assert float(div.get_attribute("data-overshoot-pct") or "nan") == pytest.approx(
                over, rel=1e-6
            )
        assert over == pytest.approx(
            100 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2)), abs=0.2
        )
        note = page.get_by_label("Last move note")
        expect(note).to_contain_text("y: settle —, overshoot —")
        expect(note).to_contain_text("true pose")
        # Time from the command: the trace's 100 s of loop time is not on the axis.
        t = page.evaluate("() => window.consoleUi.recorder.plots[0].data[0]")
        assert t[0] == 0.0
        assert t[-1] == pytest.approx(249.0)  # ms
        legend = page.get_by_label("Last move x").locator(".u-legend")
        for label in ("setpoint x (µm)", "reference (shaped) x (µm)", "measured (probes) x (µm)",
                      "true (simulator) x (µm)"):  # fmt: skip
            expect(legend).to_contain_text(label)
        expect(page.get_by_label("Last move γ").locator(".u-legend")).to_contain_text("(µrad)")
        _same_colours_everywhere(page)
        page.locator("#h-move").scroll_into_view_if_needed()
        c.screenshot("last-move")
    finally:
        c.page.context.close()


def _same_colours_everywhere(page: Any) -> None:
    """A signal has one colour: the last move's, the recorder's and the live chart's."""
    strokes = page.evaluate(
        """() => {
        const ui = window.consoleUi;
        const of = (plot) => Object.fromEntries(plot.series.slice(1).map(
          (s) => [s.label.split(" ")[0], s.stroke()]));
        return [of(ui.recorder.plots[0]), of(ui.strip.plots[0].plot)];
      }"""
    )
    last, live = strokes
    for kind in ("setpoint", "measured", "true"):
        assert last[kind] == live[kind], (kind, last, live)
    assert len(set(last.values())) == len(last)  # and each signal its own


@pytest.mark.without_3d_view
def test_last_move_plot_from_the_live_recorder(console: Console) -> None:
    """The stage process's recorder, drawn by the page."""
    assert TRACE_PATH in console.api("GET", "/openapi.json").json()["paths"]
    r = console.api("POST", "/api/move", x_um=2.0, y_um=0.0, gamma_urad=-380.0, wait=True)
    move_id = r.json()["move_id"]
    page = console.page
    expect(page.locator("#move-info")).to_contain_text(f"move {move_id},", timeout=20_000)
    x = page.get_by_label("Last move x")
    assert float(x.get_attribute("data-settle-s") or "nan") > 0
    page.get_by_role("button", name="Show recorder").click()
    expect(page.get_by_role("link", name="Download CSV")).to_be_visible()
    href = page.get_by_role("link", name="Download CSV").get_attribute("href")
    assert href is not None
    csv = console.api("GET", href)
    assert csv.status_code == 200
    assert csv.text.splitlines()[0].startswith("t_s")
    console.screenshot("recorder")
