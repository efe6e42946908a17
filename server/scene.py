"""The viser 3D scene: the stage drawn with exaggerated deflection, and click-to-setpoint.

One ``StageScene`` per process. It runs its own viser server on loopback (reached by
browsers only through the ``/viser/`` proxy, which checks the token) and a render thread
that reads the loop's frozen snapshots at up to ``rate_hz`` and pushes changed geometry
inside ``server.atomic()``. It never writes to the stage except through the loop's
public ``check`` and ``request_move``, the same validation the REST API uses.

Scene units are mm in the stage frame, z up: the base lies below z = 0 and clicks meet
the plane z = Z_CLICK_MM just above the platform (``sim.drawing``). Extending the scene
means adding a handle in ``_build_*`` and updating it in ``_render_*``; both run on the
render thread only, while viser callbacks (a thread pool, unordered) only set plain
attributes or call the loop.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from server.loop_api import LoopApi
from server.settings import Settings
from server.snapshot import StateSnapshot
from server.stages import StageError
from sim import drawing, workspace
from sim.types import FloatArray, Pose
from sim.workspace import Reachability

log = logging.getLogger(__name__)

Z_LINKS_MM = 2.0
Z_PLATFORM_MM = 3.0
# Clicks are taken in the plane the platform centre moves in, where the outline lies, so
# a click on the drawn centre asks for exactly where the platform is (no parallax).
Z_CLICK_MM = 3.2
Z_GHOST_MM = 3.4
HINGE_SCALE_URAD = 1500.0  # hinge rotation drawn at full colour (about the largest in use)
OUTLINE_RGB = (235, 175, 0)
PRESETS = ("×1", "×30", "×300", "×1000", "×5000")
SOURCE = "viser"


@dataclass(frozen=True)
class ClickOutcome:
    """What a click on the base plane did: the pose asked for, and why it was refused."""

    pose: Pose | None
    refused: str | None  # None when the move was accepted


def refusal_text(result: Reachability) -> str | None:
    """Why the loop's dry-run check refuses a pose (naming the actuator), None if reachable."""
    limiting = result.limiting
    return None if limiting is None else limiting.describe()


def _yaw_wxyz(angle_rad: float) -> FloatArray:
    return np.array([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def _triangle_segments(corners_mm: FloatArray, z_mm: float) -> FloatArray:
    p = np.column_stack([corners_mm, np.full(3, z_mm)])
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1).astype(np.float32)


class StageScene:
    """The 3D view of one stage, served by a loopback viser server."""

    def __init__(
        self,
        loop: LoopApi,
        *,
        workspace_xy_um: Callable[[float], FloatArray],
        stroke_um: tuple[float, float],
        click_gamma_urad: float,
        host: str = "127.0.0.1",
        port: int = 0,
        rate_hz: float = 30.0,
    ) -> None:
        if not 0 < rate_hz <= 30.0:
            raise ValueError("require 0 < rate_hz <= 30")
        self._loop = loop
        self._workspace = workspace_xy_um
        self._stroke = stroke_um
        self._host, self._port_asked, self._period_s = host, port, 1.0 / rate_hz
        # Written by viser callbacks, read by the render thread: plain attributes.
        self.exaggeration = drawing.EXAGGERATION_DEFAULT
        self.click_gamma_urad = float(click_gamma_urad)
        self.drawn_factor = drawing.EXAGGERATION_DEFAULT  # what the last frame used
        self.frames = 0
        self._server: viser.ViserServer | None = None
        self.handles: dict[str, Any] = {}  # viser handles by name, for tests and extensions
        self._stop = threading.Event()
        self._render_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._last_key: tuple[Any, ...] | None = None
        self._outline_key: tuple[float, float] | None = None

    @property
    def port(self) -> int:
        """The port viser actually bound (a busy one silently moves on)."""
        if self._server is None:
            raise RuntimeError("scene not started")
        return int(self._server.get_port())

    def start(self) -> None:
        # viser prints its own loopback URL whatever ``verbose`` says; browsers must use
        # the token-checked /viser/ proxy instead, so keep that address off the console.
        with contextlib.redirect_stdout(io.StringIO()):
            self._server = viser.ViserServer(host=self._host, port=self._port_asked, verbose=False)
        self._build(self._server)
        self.render()
        self._thread = threading.Thread(target=self._run, name="viser-scene", daemon=True)
        self._thread.start()
        log.info("3D scene: viser on %s:%d, served to browsers at /viser/", self._host, self.port)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                self.render()
            except StageError:  # the stage process is away: keep the last frame
                continue
            except Exception:  # a bad frame must not kill the view; the next one retries
                log.exception("3D scene frame failed")

    # --- building -------------------------------------------------------------------

    def _build(self, server: viser.ViserServer) -> None:
        server.scene.set_up_direction("+z")
        # Shadow maps cost most of a frame in software WebGL, and a flat stage gains little.
        server.scene.configure_default_lights(cast_shadow=False)
        server.initial_camera.position = (0.0, -50.0, 68.0)
        server.initial_camera.look_at = (0.0, 0.0, 0.0)
        server.gui.configure_theme(
            control_layout="floating", control_width="small", show_share_button=False
        )
        self._build_static(server)
        self._build_moving(server)
        self._build_gui(server)
        server.scene.on_click()(self._on_click)

    def _build_static(self, server: viser.ViserServer) -> None:
        sc = server.scene
        sc.add_cylinder("/base", 48.0, 1.0, (120, 126, 134), position=(0.0, 0.0, -0.6))
        sc.add_grid(
            "/grid", 100.0, 100.0, cell_size=5.0, section_size=25.0, position=(0.0, 0.0, 0.01)
        )
        rest = drawing.draw(Pose(0.0, 0.0, 0.0), 1.0)
        for i in range(3):
            base = (*rest.pzt_base_mm[i], Z_LINKS_MM)
            sc.add_icosphere(f"/stage/pzt_base{i + 1}", 1.0, (70, 70, 70), position=base)
            sc.add_label(f"/labels/pzt{i + 1}", f"PZT{i + 1}", position=base, anchor="top-center")
        # Jog directions at a glance: +x red, +y green, in a corner of the base.
        axes = np.array([[[-40, -40, 0.1], [-32, -40, 0.1]], [[-40, -40, 0.1], [-40, -32, 0.1]]])
        rgb = np.array([[[220, 40, 40]] * 2, [[40, 170, 60]] * 2], dtype=np.uint8)
        sc.add_line_segments("/axes", axes.astype(np.float32), rgb, thickness=0.8)
        for name, at in (("+x", (-30.0, -40.0, 0.1)), ("+y", (-40.0, -30.0, 0.1))):
            sc.add_label(f"/labels/{name}", name, position=at, anchor="center-center")

    def _build_moving(self, server: viser.ViserServer) -> None:
        sc, h = server.scene, self.handles
        seg = np.zeros((9, 2, 3), dtype=np.float32)
        h["links"] = sc.add_line_segments("/stage/links", seg, (60, 70, 85), thickness=1.1)
        for i in range(3):
            h[f"pzt{i}"] = sc.add_box(
                f"/stage/pzt{i + 1}",
                color=(40, 60, 160),
                dimensions=(drawing.PZT_LENGTH_MM, 5.0, 5.0),
            )
            for j, name in enumerate("ABC"):
                h[f"hinge{i}{j}"] = sc.add_icosphere(
                    f"/stage/hinge_{name}{i + 1}", radius=1.5, color=(215, 215, 215)
                )
        tri = np.column_stack([drawing.platform_corners_mm(), np.zeros(3)]).astype(np.float32)
        faces = np.array([[0, 1, 2]], dtype=np.uint32)
        h["platform"] = sc.add_mesh_simple(
            "/platform", tri, faces, color=(150, 170, 200), opacity=0.4, side="double"
        )
        sc.add_icosphere("/platform/centre", radius=0.8, color=(30, 30, 30))
        h["setpoint"] = sc.add_mesh_simple(
            "/setpoint", tri, faces, color=(60, 200, 90), opacity=0.25, side="double"
        )
        cross = np.array([[[-2, 0, 0], [2, 0, 0]], [[0, -2, 0], [0, 2, 0]]], dtype=np.float32)
        sc.add_line_segments("/setpoint/centre", cross, (20, 140, 50), thickness=0.4)
        h["measured"] = sc.add_line_segments(
            "/measured",
            _triangle_segments(drawing.platform_corners_mm(), 0.0),
            (240, 130, 20),
            thickness=0.5,
        )
        h["outline"] = sc.add_line_segments(
            "/workspace", np.zeros((1, 2, 3), np.float32), OUTLINE_RGB, thickness=0.5
        )

    def _build_gui(self, server: viser.ViserServer) -> None:
        gui, h = server.gui, self.handles
        h["factor"] = gui.add_number(
            "Exaggeration ×",
            self.exaggeration,
            min=drawing.EXAGGERATION_MIN,
            max=drawing.EXAGGERATION_MAX,
            step=1.0,
        )
        h["presets"] = gui.add_button_group("Presets", PRESETS)
        h["gamma"] = gui.add_number(
            "Click γ (µrad)",
            self.click_gamma_urad,
            step=1.0,
            hint="γ of the setpoint a click on the base plane sets",
        )
        h["gamma_from_setpoint"] = gui.add_button("Click γ ← setpoint γ")
        h["info"] = gui.add_markdown("")

        h["factor"].on_update(self._on_factor)
        h["presets"].on_click(self._on_preset)
        h["gamma"].on_update(self._on_gamma)
        h["gamma_from_setpoint"].on_click(self._on_gamma_from_setpoint)

    def set_exaggeration(self, k: float) -> None:
        """The factor asked for, clamped to ×1…×5000; the next frame draws it."""
        if math.isfinite(k):
            self.exaggeration = min(max(k, drawing.EXAGGERATION_MIN), drawing.EXAGGERATION_MAX)

    def _on_factor(self, _: object) -> None:
        self.set_exaggeration(float(self.handles["factor"].value))

    def _on_preset(self, _: object) -> None:
        self.set_exaggeration(float(str(self.handles["presets"].value).lstrip("×")))
        self.handles["factor"].value = self.exaggeration

    def _on_gamma(self, _: object) -> None:
        g = float(self.handles["gamma"].value)
        if math.isfinite(g):
            self.click_gamma_urad = g

    def _on_gamma_from_setpoint(self, _: object) -> None:
        self.click_gamma_urad = float(self._loop.snapshot().setpoint.gamma_urad)
        self.handles["gamma"].value = round(self.click_gamma_urad, 3)

    # --- clicks ---------------------------------------------------------------------

    def _on_click(self, event: viser.SceneClickEvent) -> None:
        hit = drawing.ray_to_plane_mm(event.ray_origin, event.ray_direction, Z_CLICK_MM)
        if hit is None:
            return
        outcome = self.click(hit)
        if outcome.refused is not None:
            event.client.add_notification(
                "Setpoint refused", outcome.refused, color="red", auto_close_seconds=6.0
            )
        elif outcome.pose is not None:
            p = outcome.pose
            event.client.add_notification(
                "Setpoint",
                f"x {p.x_um:.3f} µm, y {p.y_um:.3f} µm, γ {p.gamma_urad:.2f} µrad",
                color="green",
                auto_close_seconds=3.0,
            )

    def click(self, point_mm: tuple[float, float]) -> ClickOutcome:
        """Set the x-y setpoint from a base-plane point (mm), through the drawn factor.

        The pose is dry-run checked first; an unreachable one is refused, naming the
        limiting actuator, and nothing is sent to the stage.
        """
        pose = drawing.click_to_pose(point_mm, self.drawn_factor, self.click_gamma_urad)
        why = refusal_text(self._loop.check(pose))
        if why is not None:
            log.info("click at %s refused: %s", pose, why)
            return ClickOutcome(pose, why)
        try:
            self._loop.request_move(pose, SOURCE)
        except StageError as exc:  # the loop's own refusal: halted, faulted, held by a run
            return ClickOutcome(pose, str(exc) or type(exc).__name__)
        return ClickOutcome(pose, None)

    # --- rendering ------------------------------------------------------------------

    def render(self) -> None:
        """Draw the current snapshot if anything visible changed (any thread, serialised)."""
        with self._render_lock:
            self._render_locked()

    def _render_locked(self) -> None:
        server = self._server
        if server is None:
            return
        snap = self._loop.snapshot()
        shown = snap.true or snap.measured or snap.setpoint
        key = (
            shown,
            snap.setpoint,
            snap.measured,
            snap.strain_um,
            self.exaggeration,
            self.click_gamma_urad,
        )
        if key == self._last_key:
            return
        self._last_key = key
        poses = [p for p in (shown, snap.setpoint, snap.measured) if p is not None]
        k = min(drawing.reachable_factor(p, self.exaggeration) for p in poses)
        with server.atomic():
            self._render_stage(drawing.draw(shown, k), snap)
            self._render_platforms(snap, k)
            self._render_outline(k)
        self.drawn_factor = k
        self.frames += 1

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

    def _render_outline(self, k: float) -> None:
        key = (k, self.click_gamma_urad)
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


def start_scene(loop: LoopApi, settings: Settings) -> StageScene:
    """The scene of the app's loop (``server.loop_api.LoopApi``), started on loopback.

    The workspace outline uses the loop's kinematics and the stage's stroke, exactly as
    ``GET /api/workspace`` does; clicks start at the γ where the x-y section is widest.
    """
    kin, stroke = loop.kinematics, loop.stage.info.stroke
    g_lo, g_hi = workspace.extremes(kin, stroke).gamma_urad
    scene = StageScene(
        loop,
        workspace_xy_um=lambda g: workspace.section_xy_um(kin, stroke, g),
        stroke_um=(stroke.min_um, stroke.max_um),
        click_gamma_urad=round(0.5 * (g_lo + g_hi), 1),
        port=settings.viser_port,
        rate_hz=min(30.0, float(settings.ws_hz)),
    )
    scene.start()
    return scene
