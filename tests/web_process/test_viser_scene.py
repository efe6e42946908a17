"""The viser scene on the real loop (virtual clock): clicks go through the loop's
validation, refusals name the actuator and move nothing, frames follow the stage."""

from __future__ import annotations

import math
import socket
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.console import StageConsole
from server.web_process.view3d.scene import StageScene, refusal_text
from server.web_process.view3d.view import HIDDEN_TAB_RATE_HZ, View
from sim import drawing
from sim.types import Pose


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(clock="virtual", data_dir=tmp_path)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def scene(client: TestClient) -> StageScene:
    sc: StageScene = client.app.state.scene  # type: ignore[attr-defined]
    return sc


@pytest.fixture
def view(scene: StageScene) -> View:
    """A viewer drawn in the server's scope, as a connected browser's view is in its own."""
    return scene.add_view(scene.server, "test")


def test_viser_listens_on_a_private_unix_socket(scene: StageScene) -> None:
    path = scene.socket_path
    assert stat.S_ISSOCK(path.stat().st_mode)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(2)
        s.connect(str(path))


def test_click_gamma_starts_mid_range(client: TestClient, view: View) -> None:
    lo, hi = client.get("/api/workspace").json()["gamma_range_urad"]
    assert view.click_gamma_urad == pytest.approx(0.5 * (lo + hi), abs=0.1)


@pytest.mark.parametrize("point_mm", [(0.0, 0.0), (1.5, -0.9), (-2.0, 1.0)])
def test_reachable_click_sets_the_setpoint(
    scene: StageScene, view: View, loop: StageConsole, point_mm: tuple[float, float]
) -> None:
    outcome = scene.click(point_mm, view)
    assert outcome.refused is None
    expected = drawing.click_to_pose(point_mm, view.drawn_factor, view.click_gamma_urad)
    assert outcome.pose == expected
    snap = loop.advance(0.01)
    assert_allclose(snap.setpoint, expected)
    assert loop.check(snap.setpoint).reachable


def test_unreachable_click_is_refused_naming_the_actuator(
    scene: StageScene, view: View, loop: StageConsole
) -> None:
    before = loop.advance(0.01)
    seq = loop.bus.last_seq
    outcome = scene.click((60.0, 0.0), view)
    assert outcome.refused is not None
    assert "PZT" in outcome.refused
    after = loop.advance(0.05)
    assert after.setpoint == before.setpoint
    assert after.move_id == before.move_id
    # Logged, so every page's event log and message bar can show who was refused.
    (event,) = [e for e in loop.bus.since(seq) if e.kind == "refused"]
    assert event.source == "viser"
    assert event.data["reason"] == outcome.refused


def test_click_on_a_halted_stage_is_refused(
    scene: StageScene, view: View, loop: StageConsole
) -> None:
    loop.halt("test")
    before = loop.advance(0.01)
    outcome = scene.click((0.0, 0.0), view)
    assert outcome.refused is not None
    assert "halt" in outcome.refused.lower()
    assert loop.advance(0.01).move_id == before.move_id


def test_frames_follow_the_stage_at_the_drawn_factor(
    scene: StageScene, view: View, loop: StageConsole
) -> None:
    view.set_exaggeration(300.0)
    loop.request_move(Pose(5.0, -3.0, -380.0), "test")
    snap = loop.advance(0.3)
    scene.render(force=True)
    k = view.drawn_factor
    assert k == 300.0
    assert snap.true is not None
    assert_allclose(
        view.handles["platform"].position[:2], [k * snap.true.x_um / 1e3, k * snap.true.y_um / 1e3]
    )
    ghost, _ = drawing.platform_transform(snap.setpoint, k)
    assert_allclose(view.handles["setpoint"].position[:2], ghost, rtol=1e-6)
    frames = view.frames
    scene.render(force=True)  # nothing changed: no new frame is pushed
    assert view.frames == frames


def test_each_viewer_has_its_own_factor_pause_and_rate(
    scene: StageScene, view: View, loop: StageConsole
) -> None:
    other = scene.add_view(scene.server, "other")
    other.set_exaggeration(30.0)
    loop.request_move(Pose(2.0, 1.0, -380.0), "test")
    loop.advance(0.3)
    scene.render(force=True)
    assert (view.drawn_factor, other.drawn_factor) == (300.0, 30.0)
    assert "×30**" in other.handles["info"].content
    assert "×300**" in view.handles["info"].content
    # A paused view gets no frames while the stage moves; the other one does.
    other.paused = True
    other_frames = other.frames
    view.set_rate(scene.rate_hz)
    loop.request_move(Pose(3.0, 1.0, -380.0), "test")
    snap = loop.advance(0.3)
    ghost, _ = drawing.platform_transform(snap.setpoint, 300.0)
    deadline = time.monotonic() + 5.0  # the render thread draws the live view meanwhile
    while not np.allclose(view.handles["setpoint"].position[:2], ghost, rtol=1e-6):
        scene.render()
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert other.frames == other_frames
    # A view at 2 Hz is not due again a frame period (1/30 s) after its last frame.
    view.set_rate(2.0)
    assert view.rate_hz == 2.0
    assert not view.due(time.monotonic())
    view.set_rate(1000.0)
    assert view.rate_hz == scene.rate_hz


def test_exaggeration_is_clamped_and_limited_by_reach(
    scene: StageScene, view: View, loop: StageConsole
) -> None:
    view.set_exaggeration(1e9)
    assert view.exaggeration == drawing.EXAGGERATION_MAX
    view.set_exaggeration(math.nan)
    assert view.exaggeration == drawing.EXAGGERATION_MAX
    view.set_exaggeration(0.1)
    assert view.exaggeration == drawing.EXAGGERATION_MIN
    view.set_exaggeration(drawing.EXAGGERATION_MAX)
    loop.request_move(Pose(10.0, 0.0, -380.0), "test")
    loop.advance(0.3)
    scene.render(force=True)
    assert 1.0 < view.drawn_factor < drawing.EXAGGERATION_MAX
    assert "limited" in view.handles["info"].content
    # Clicks map through the factor actually drawn, so they land where they are seen.
    outcome = scene.click((0.0, 0.0), view)
    assert outcome.pose is not None


def test_outline_is_the_workspace_section(client: TestClient, view: View) -> None:
    g = view.click_gamma_urad
    poly = np.array(client.get(f"/api/workspace?gamma_urad={g}").json()["polygon_xy_um"])
    pts = view.handles["outline"].points
    assert pts.shape == (len(poly), 2, 3)
    assert_allclose(pts[:, 0, :2], poly * view.drawn_factor / 1e3, rtol=1e-5, atol=1e-6)


def test_refusal_text_reads_the_loop_check(loop: StageConsole) -> None:
    assert refusal_text(loop.check(Pose(0.0, 0.0, -380.0))) is None
    text = refusal_text(loop.check(Pose(200.0, 0.0, -380.0)))
    assert text is not None
    assert text.startswith("PZT")


def test_a_hidden_tab_lowers_only_its_own_pages_view(client: TestClient, scene: StageScene) -> None:
    mine = scene.add_view(scene.server, "mine", page_key="page-one-key")
    other = scene.add_view(scene.server, "theirs", page_key="page-two-key")
    mine.set_rate(30.0)
    other.set_rate(30.0)
    assert scene.set_tab_hidden("page-one-key", True) == [mine]
    assert (mine.effective_rate_hz, other.effective_rate_hz) == (HIDDEN_TAB_RATE_HZ, 30.0)
    mine.render(scene._stage.snapshot())
    # A frame a second: not due half a second after its last frame, due a second after.
    now = time.monotonic()
    assert not mine.due(now + 0.5)
    assert mine.due(now + 1.0)
    assert other.due(now + 0.05)
    # Through the API: the page's own key, its state back; unknown keys 404, bad ones 422.
    r = client.put("/api/view/page-one-key", json={"hidden": False})
    assert r.status_code == 200, r.text
    assert r.json()["tab_hidden"] is False
    assert r.json()["effective_rate_hz"] == 30.0
    assert mine.effective_rate_hz == 30.0
    assert client.put("/api/view/nobody-here", json={"hidden": True}).status_code == 404
    assert client.get("/api/view/no").status_code == 422  # shorter than a key
    assert client.put("/api/view/page-one-key", json={"hidden": "yes"}).status_code == 422
    # A view that reconnects under a key hidden just now starts at the hidden rate.
    scene.set_tab_hidden("page-two-key", True)
    again = scene.add_view(scene.server, "theirs-again", page_key="page-two-key")
    assert again.tab_hidden
    assert client.get("/api/view/page-two-key").json()["viewers"] == 2


def _render_until(scene: StageScene, done: Callable[[], bool], what: str) -> None:
    """Render until ``done()``: the scene reads the web side's snapshot, which follows the
    stage process's by up to one stream period."""
    deadline = time.monotonic() + 5.0
    while True:
        scene.render(force=True)
        if done():
            return
        assert time.monotonic() < deadline, f"not {what} within 5 s"
        time.sleep(0.01)


def test_a_running_scan_is_drawn_in_the_base_plane_and_gone_after_it(
    client: TestClient, scene: StageScene, view: View, loop: StageConsole
) -> None:
    # 20 s of loop time: on the virtual clock the scan steps the loop itself, as fast as
    # the CPU goes, and a 1.6 s scan could end before this test looked at it.
    body = {"pattern": "raster", "size_um": [4.0, 4.0], "lines": 100, "points_per_line": 20,
            "line_rate_hz": 5.0}  # fmt: skip
    started = client.post("/api/scans", json=body)
    assert started.status_code == 201, started.text
    scan_id = started.json()["id"]
    held = loop.loop.wait_until(lambda s: s.owner == f"run:scan-{scan_id}", 10.0)
    assert held, client.get(f"/api/scans/{scan_id}").json()
    path = view.handles["scan_path"]
    _render_until(scene, lambda: bool(path.visible), "the scan's path drawn")
    pts = np.asarray(path.points)
    k = view.drawn_factor
    # The raster's x-y extent, drawn at the frame's scale (µm → mm as the platform is).
    centre = np.array(client.get(f"/api/scans/{scan_id}").json()["params"]["center_um"])
    span_mm = pts[:, :, :2].reshape(-1, 2).max(axis=0) - pts[:, :, :2].reshape(-1, 2).min(axis=0)
    assert span_mm == pytest.approx([4.0 * k / 1000] * 2, rel=0.2)
    mid_mm = 0.5 * (
        pts[:, :, :2].reshape(-1, 2).max(axis=0) + pts[:, :, :2].reshape(-1, 2).min(axis=0)
    )
    assert mid_mm == pytest.approx(centre * k / 1000, abs=0.2 * 4.0 * k / 1000)
    client.post(f"/api/scans/{scan_id}/stop")
    # Stopped, or at the latest ended: 30 s of loop time is past the path's own 20 s.
    assert loop.loop.wait_until(lambda s: s.owner is None, 30.0)
    _render_until(scene, lambda: not view.handles["scan_path"].visible, "the path gone")
