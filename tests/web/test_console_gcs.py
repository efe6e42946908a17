"""The console in a browser driving the GCS emulator over TCP, as it would drive an E-727."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_console import Console, open_console, require_chromium, said_at, watch_texts
from playwright.sync_api import expect

from server.common.settings import Settings
from server.emulator import EmulatedController, EmulatorServer
from server.in_process import create_app
from server.web_process.testing import serve_in_thread

pytestmark = pytest.mark.browser
MID = {"x_um": 0.0, "y_um": 0.0, "gamma_urad": -380.0}


@pytest.fixture(scope="module")
def emulator() -> Iterator[EmulatorServer]:
    require_chromium()
    server = EmulatorServer(EmulatedController(seed=3), port=0)
    server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def gcs_live(emulator: EmulatorServer, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    settings = Settings(
        stage="gcs",
        stage_options={"address": f"127.0.0.1:{emulator.port}"},
        data_dir=Path(tmp_path_factory.mktemp("gcs-web")),
    )
    with serve_in_thread(create_app(settings)) as url:
        yield url


@pytest.fixture
def gcs_console(browser: Any, gcs_live: str) -> Iterator[Console]:
    c = open_console(browser, gcs_live, view3d=False)
    yield c
    c.page.context.close()


def test_the_page_drives_the_emulated_controller(
    gcs_console: Console, emulator: EmulatorServer
) -> None:
    page, device = gcs_console.page, emulator.device
    expect(page.get_by_role("status", name="Stage kind")).to_contain_text("GCS stage")
    r = gcs_console.api("POST", "/api/move", **MID, wait=True, timeout_s=10)
    assert r.status_code == 200, r.text
    before = device.servo.targets.copy()
    movs = device.counts["MOV"]
    page.get_by_label("step 1 µm").check()
    page.get_by_role("button", name="Jog +x").click()
    s = gcs_console.wait_for(lambda s: abs(s["setpoint"]["x_um"] - 1.0) < 1e-9 and s["on_target"])
    assert device.counts["MOV"] > movs  # the jog went out as MOV commands over TCP
    moved = device.servo.targets - before
    expected = np.linalg.solve(
        np.asarray(gcs_console.api("GET", "/api/controller").json()["parameters"]["jacobian"]),
        [1.0, 0.0, 0.0],
    )
    assert np.allclose(moved, expected, atol=0.05)  # the inverse Jacobian's +1 µm in x
    assert s["measured"]["x_um"] == pytest.approx(1.0, abs=0.5)  # from the probes on TSP? 4-6
    page.get_by_role("button", name="HALT").click()
    gcs_console.wait_for(lambda s: s["halted"])
    assert device.counts["#24"] >= 1  # the single-byte stop reached the controller
    expect(page.get_by_role("status", name="Stage state")).to_have_text("halted")
    gcs_console.screenshot("gcs-halted")


def test_a_lost_link_and_its_return_are_true_on_the_page_within_a_second(
    gcs_console: Console, emulator: EmulatorServer
) -> None:
    """The issue's case: the link to the controller lost, then back. Every pill follows the
    server's state within the second, in words for operators, and says how to recover."""
    page = gcs_console.page
    r = gcs_console.api("POST", "/api/move", **MID, wait=True, timeout_s=10)
    assert r.status_code == 200, r.text
    watch_texts(page)
    emulator.device.faults.disconnect_in = 1  # the controller drops the link
    gcs_console.wait_for(lambda s: not s["connected"], timeout_s=10)
    lost = time.time()
    conn = page.get_by_role("status", name="Connection")
    expect(conn).to_have_text("stage link lost")
    at = said_at(page, "conn", "stage link lost", lost - 1.0)
    assert at is not None
    assert at - lost < 1.0
    guide = page.get_by_role("status", name="What to do next")
    expect(guide).to_contain_text("press Reset")  # lost, or already back: the same way out
    assert "NotConnectedError" not in (guide.text_content() or "")
    gcs_console.screenshot("gcs-link-lost")
    back_state = gcs_console.wait_for(lambda s: s["connected"], timeout_s=30)
    back = time.time()
    expect(conn).to_have_text("connected")
    at = said_at(page, "conn", "connected", back - 1.0)
    assert at is not None
    assert at - back < 1.0
    # Back, but halted until Reset: the page says so and what to press, never "ready".
    state = page.get_by_role("status", name="Stage state")
    expect(state).not_to_have_text("ready")
    expect(guide).to_contain_text("press Reset")
    expect(page.locator("#sp-x")).to_have_text(f"{back_state['setpoint']['x_um']:.3f}")
    gcs_console.screenshot("gcs-link-back")
    page.get_by_role("button", name="Reset").click()
    expect(state).to_have_text("ready")
    s = gcs_console.state()
    expect(page.locator("#sp-x")).to_have_text(
        f"{s['setpoint']['x_um']:.3f}".replace("-0.000", "0.000")
    )
