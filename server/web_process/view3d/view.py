"""One viewer's part of the 3D scene: its moving handles, its controls, its frames.

Every browser connected to the viser server gets its own ``View`` (built on its
``ClientHandle``, so its nodes and controls are local to it): one operator's
exaggeration, pause or update rate never changes another's. The static base lives in
the server's shared scene (``server.web_process.view3d.scene``). A view is drawn by the scene's
render
thread only; viser callbacks (a thread pool, unordered) just set its plain attributes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import viser

from server.common.snapshot import StateSnapshot
from sim import drawing
from sim.types import FloatArray, Pose

Z_LINKS_MM = 2.0
Z_PLATFORM_MM = 3.0
# Clicks are taken in the plane the platform centre moves in, where the outline lies, so
# a click on the drawn centre asks for exactly where the platform is (no parallax).
Z_CLICK_MM = 3.2
Z_GHOST_MM = 3.4
HINGE_SCALE_URAD = 1500.0  # hinge rotation drawn at full colour (about the largest in use)
OUTLINE_RGB = (235, 175, 0)
SCAN_PATH_RGB = (170, 60, 200)  # the scan panel's path colour
PRESETS = ("×1", "×30", "×300", "×1000", "×5000")
# The update-rate choices of the view's panel, the default first. viser draws a frame per
# update, and the probes' noise changes every update, so this rate is the view's cost:
# on software WebGL 30 Hz could freeze a page for seconds (docs/console.md has figures).
RATES_HZ = ("10", "30", "2")
# While its page's tab is hidden a view gets this rate: nobody looks, and a hidden tab's
# browser throttles it anyway, but the frames would queue and be replayed when it shows.
# One a second keeps it current, so it is live the moment the tab shows, with no reload.
HIDDEN_TAB_RATE_HZ = 1.0
STORAGE_KEY = "microstage.exaggeration"  # the browser remembers its factor across reloads


class SceneTarget(Protocol):
    """What a view draws into: the viser server or one client (both have these)."""

    scene: viser.SceneApi
    gui: viser.GuiApi

    def atomic(self) -> Any: ...


def _yaw_wxyz(angle_rad: float) -> FloatArray:
    return np.array([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def _triangle_segments(corners_mm: FloatArray, z_mm: float) -> FloatArray:
    p = np.column_stack([corners_mm, np.full(3, z_mm)])
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1).astype(np.float32)


class View:
    """The moving part of the drawing and the controls, for one viewer."""

    def __init__(
        self,
        target: SceneTarget,
        *,
        workspace_xy_um: Callable[[float], FloatArray],
        stroke_um: tuple[float, float],
        click_gamma_urad: float,
        max_rate_hz: float,
        prefix: str = "",
        page_key: str | None = None,
    ) -> None:
        self.target = target
        self.page_key = (
            page_key  # the page's view key (``server.web_process.view3d.proxy``), if it sent one
        )
        self._prefix = prefix  # names must differ between views in one scope
        self._workspace = workspace_xy_um
        self._stroke = stroke_um
        # Written by viser callbacks, read by the render thread: plain attributes.
        self.exaggeration = drawing.EXAGGERATION_DEFAULT
        self.click_gamma_urad = float(click_gamma_urad)
        self.paused = False
        self.tab_hidden = False  # its page says its tab is hidden (PUT /api/view/{key})
        self.max_rate_hz = max_rate_hz
        self.rate_hz = min(float(RATES_HZ[0]), max_rate_hz)
        self.drawn_factor = drawing.EXAGGERATION_DEFAULT  # what the last frame used
        self.frames = 0
        self.handles: dict[str, Any] = {}  # viser handles by name, for tests and extensions
        self.on_factor_change: Callable[[float], None] | None = None
        self._last_key: tuple[Any, ...] | None = None
        self._outline_key: tuple[float, float, int] | None = None
        self.scan_path_um: tuple[int, FloatArray] | None = None  # (scan id, x-y µm) to draw
        self._path_key: tuple[float, int] | None = None
        self._last_frame_s = -math.inf
        self._build_moving(target.scene)
        self._build_gui(target.gui)

    # --- building -------------------------------------------------------------------

    def _build_moving(self, sc: viser.SceneApi) -> None:
        h, n = self.handles, self._prefix
        seg = np.zeros((9, 2, 3), dtype=np.float32)
        h["links"] = sc.add_line_segments(f"{n}/stage/links", seg, (60, 70, 85), thickness=1.1)
        for i in range(3):
            h[f"pzt{i}"] = sc.add_box(
                f"{n}/stage/pzt{i + 1}",
                color=(40, 60, 160),
                dimensions=(drawing.PZT_LENGTH_MM, 5.0, 5.0),
            )
            for j, name in enumerate("ABC"):
                h[f"hinge{i}{j}"] = sc.add_icosphere(
                    f"{n}/stage/hinge_{name}{i + 1}", radius=1.5, color=(215, 215, 215)
                )
        tri = np.column_stack([drawing.platform_corners_mm(), np.zeros(3)]).astype(np.float32)
        faces = np.array([[0, 1, 2]], dtype=np.uint32)
        h["platform"] = sc.add_mesh_simple(
            f"{n}/platform", tri, faces, color=(150, 170, 200), opacity=0.4, side="double"
        )
        sc.add_icosphere(f"{n}/platform/centre", radius=0.8, color=(30, 30, 30))
        h["setpoint"] = sc.add_mesh_simple(
            f"{n}/setpoint", tri, faces, color=(60, 200, 90), opacity=0.25, side="double"
        )
        cross = np.array([[[-2, 0, 0], [2, 0, 0]], [[0, -2, 0], [0, 2, 0]]], dtype=np.float32)
        sc.add_line_segments(f"{n}/setpoint/centre", cross, (20, 140, 50), thickness=0.4)
        h["measured"] = sc.add_line_segments(
            f"{n}/measured",
            _triangle_segments(drawing.platform_corners_mm(), 0.0),
            (240, 130, 20),
            thickness=0.5,
        )
        h["outline"] = sc.add_line_segments(
            f"{n}/workspace", np.zeros((1, 2, 3), np.float32), OUTLINE_RGB, thickness=0.5
        )
        h["scan_path"] = sc.add_line_segments(
            f"{n}/scan_path", np.zeros((1, 2, 3), np.float32), SCAN_PATH_RGB, thickness=0.4
        )
        h["scan_path"].visible = False

    def _build_gui(self, gui: viser.GuiApi) -> None:
        h = self.handles
        h["factor"] = gui.add_number(
            "Exaggeration ×",
            self.exaggeration,
            min=drawing.EXAGGERATION_MIN,
            max=drawing.EXAGGERATION_MAX,
            step=1.0,
            hint="this browser's factor only",
        )
        h["presets"] = gui.add_button_group("Presets", PRESETS)
        h["gamma"] = gui.add_number(
            "Click γ (µrad)",
            self.click_gamma_urad,
            step=1.0,
            hint="γ of the setpoint a click on the base plane sets",
        )
        h["gamma_from_setpoint"] = gui.add_button("Click γ ← setpoint γ")
        h["paused"] = gui.add_checkbox("Pause view", False, hint="stop updating this view")
        rates = tuple(r for r in RATES_HZ if float(r) <= self.max_rate_hz) or (
            f"{self.max_rate_hz:g}",
        )
        h["rate"] = gui.add_dropdown("Updates (Hz)", rates, initial_value=rates[0])
        h["info"] = gui.add_markdown("")

        h["factor"].on_update(lambda _: self.set_exaggeration(float(h["factor"].value)))
        h["presets"].on_click(self._on_preset)
        h["gamma"].on_update(self._on_gamma)
        h["paused"].on_update(lambda _: setattr(self, "paused", bool(h["paused"].value)))
        h["rate"].on_update(lambda _: self.set_rate(float(h["rate"].value)))

    # --- controls (any thread) -----------------------------------------------------

    def set_exaggeration(self, k: float) -> None:
        """The factor asked for, clamped to ×1…×5000; the next frame draws it."""
        if math.isfinite(k):
            self.exaggeration = min(max(k, drawing.EXAGGERATION_MIN), drawing.EXAGGERATION_MAX)
            if self.on_factor_change is not None:
                self.on_factor_change(self.exaggeration)

    def set_rate(self, rate_hz: float) -> None:
        """Frames per second pushed to this viewer, at most the scene's rate."""
        if math.isfinite(rate_hz) and rate_hz > 0:
            self.rate_hz = min(rate_hz, self.max_rate_hz)

    def _on_preset(self, _: object) -> None:
        self.set_exaggeration(float(str(self.handles["presets"].value).lstrip("×")))
        self.handles["factor"].value = self.exaggeration

    def _on_gamma(self, _: object) -> None:
        g = float(self.handles["gamma"].value)
        if math.isfinite(g):
            self.click_gamma_urad = g

    def set_click_gamma(self, gamma_urad: float) -> None:
        self.click_gamma_urad = float(gamma_urad)
        self.handles["gamma"].value = round(self.click_gamma_urad, 3)

    def click_pose(self, point_mm: tuple[float, float]) -> Pose:
        """The pose a base-plane click asks for, through the factor this view drew."""
        return drawing.click_to_pose(point_mm, self.drawn_factor, self.click_gamma_urad)

    # --- rendering (the render thread) -----------------------------------------------

    @property
    def effective_rate_hz(self) -> float:
        """Frames per second it gets now: its chosen rate, lowered while its tab is hidden."""
        return min(self.rate_hz, HIDDEN_TAB_RATE_HZ) if self.tab_hidden else self.rate_hz

    def due(self, now_s: float) -> bool:
        """Whether this view wants a frame now: not paused, and its period has passed."""
        period_s = 1.0 / self.effective_rate_hz
        return not self.paused and now_s - self._last_frame_s >= period_s - 1e-3

    def render(self, snap: StateSnapshot) -> bool:
        """Draw ``snap`` if anything this view shows changed; True when a frame was sent."""
        self._last_frame_s = time.monotonic()
        shown = snap.true or snap.measured or snap.setpoint
        key = (
            shown,
            snap.setpoint,
            snap.measured,
            snap.strain_um,
            self.exaggeration,
            self.click_gamma_urad,
            snap.kinematics_version,
            None if self.scan_path_um is None else self.scan_path_um[0],
        )
        if key == self._last_key:
            return False
        self._last_key = key
        poses = [p for p in (shown, snap.setpoint, snap.measured) if p is not None]
        k = min(drawing.reachable_factor(p, self.exaggeration) for p in poses)
        with self.target.atomic():
            self._render_stage(drawing.draw(shown, k), snap)
            self._render_platforms(snap, k)
            self._render_outline(k, snap.kinematics_version)
            self._render_scan_path(k)
        self.drawn_factor = k
        self.frames += 1
        return True

    def _render_stage(self, d: drawing.StageDrawing, snap: StateSnapshot) -> None:
        h = self.handles
        seg2 = d.link_segments_mm()
        seg = np.concatenate([seg2, np.full((9, 2, 1), Z_LINKS_MM)], axis=2)
        h["links"].points = seg.astype(np.float32)
        for i in range(3):
            vec = d.contact_mm[i] - d.pzt_base_mm[i]
            length = float(np.hypot(*vec))
            box = h[f"pzt{i}"]
            box.position = (*(d.pzt_base_mm[i] + 0.5 * vec), Z_LINKS_MM)
            box.wxyz = _yaw_wxyz(math.atan2(vec[1], vec[0]))
            box.dimensions = (length, drawing.PZT_WIDTH_MM, drawing.PZT_WIDTH_MM)
            box.color = drawing.extension_rgb(snap.strain_um[i], self._stroke)
            for j, pts in enumerate((d.a_mm, d.b_mm, d.c_mm)):
                hinge = h[f"hinge{i}{j}"]
                hinge.position = (*pts[i], Z_LINKS_MM)
                hinge.color = drawing.diverging_rgb(d.hinge_true_urad[i, j], HINGE_SCALE_URAD)
        h["platform"].position = (*d.centre_mm, Z_PLATFORM_MM)
        h["platform"].wxyz = _yaw_wxyz(d.gamma_rad)

    def _render_platforms(self, snap: StateSnapshot, k: float) -> None:
        for name, pose, z in (
            ("setpoint", snap.setpoint, Z_GHOST_MM),
            ("measured", snap.measured, Z_GHOST_MM + 0.2),
        ):
            handle = self.handles[name]
            handle.visible = pose is not None
            if pose is not None:
                pos, wxyz = drawing.platform_transform(pose, k)
                handle.position = (*pos, z)
                handle.wxyz = wxyz

    def _render_scan_path(self, k: float) -> None:
        """The running scan's path in the base plane, at the frame's scale; gone after it."""
        path = self.scan_path_um
        key = (k, path[0]) if path is not None else None
        if key == self._path_key:
            return
        self._path_key = key
        handle = self.handles["scan_path"]
        segs = drawing.path_mm(path[1], k) if path is not None else np.empty((0, 2, 2))
        handle.visible = len(segs) > 0
        if len(segs):
            z = np.full((len(segs), 2, 1), Z_CLICK_MM + 0.1)
            handle.colors = np.tile(np.array(SCAN_PATH_RGB, np.uint8), (len(segs), 2, 1))
            handle.points = np.concatenate([segs, z], axis=2).astype(np.float32)

    def _render_outline(self, k: float, kinematics_version: int) -> None:
        """The reachable x-y section at the click γ, redrawn when a calibration changes it."""
        key = (k, self.click_gamma_urad, kinematics_version)
        if key == self._outline_key:
            return
        self._outline_key = key
        segs = drawing.outline_mm(self._workspace(self.click_gamma_urad), k)
        handle = self.handles["outline"]
        handle.visible = len(segs) > 0
        if len(segs):
            z = np.full((len(segs), 2, 1), Z_CLICK_MM)
            # Colours are per point: they must follow the polygon's vertex count.
            handle.colors = np.tile(np.array(OUTLINE_RGB, np.uint8), (len(segs), 2, 1))
            handle.points = np.concatenate([segs, z], axis=2).astype(np.float32)
        limited = "" if k >= self.exaggeration else " (limited by the linkage's reach)"
        self.handles["info"].content = (
            f"Drawn at **×{k:.0f}**{limited}. Click the base plane to set x-y at "
            f"γ = {self.click_gamma_urad:.1f} µrad; the yellow outline is what is reachable "
            "there. Ghost green: setpoint; orange: measured; blue: the stage."
        )
