"""The viser 3D scene: the stage drawn with exaggerated deflection, and click-to-setpoint.

One ``StageScene`` per process. It runs its own viser server on a private Unix socket
(``server.web_process.view3d.uds``; reached by browsers only through the ``/viser/`` proxy, which
checks the token, Host and Origin), draws the static
base once in the shared scene, gives every connected browser its own ``View``
(``server/web_process/view3d/view.py``: the moving parts and the controls, local to that client) and
runs a render thread that reads the loop's frozen snapshots and pushes each view the
changed geometry at that view's own rate, unless it is paused. It never writes to the
stage except through the loop's public ``check`` and ``request_move``, the same
validation the REST API uses.

Scene units are mm in the stage frame, z up: the base lies below z = 0 and clicks meet
the plane z = Z_CLICK_MM just above the platform (``sim.drawing``).
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from server.common.errors import StageError
from server.common.settings import Settings
from server.common.snapshot import StateSnapshot
from server.web_process.view3d import uds as viser_uds
from server.web_process.view3d import view as scene_view
from server.web_process.view3d.view import Z_CLICK_MM, View
from server.wire import ops
from server.wire.port import StagePort
from sim import drawing, workspace
from sim.types import FloatArray, Pose
from sim.workspace import Reachability

log = logging.getLogger(__name__)

PRESETS = scene_view.PRESETS
SOURCE = "viser"
_LOCAL_READ_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class ClickOutcome:
    """What a click on the base plane did: the pose asked for, and why it was refused."""

    pose: Pose | None
    refused: str | None  # None when the move was accepted


def refusal_text(result: Reachability) -> str | None:
    """Why the loop's dry-run check refuses a pose (naming the actuator), None if reachable."""
    limiting = result.limiting
    return None if limiting is None else limiting.describe()


class StageScene:
    """The 3D view of one stage, served by a viser server on a Unix socket, a ``View`` a viewer."""

    def __init__(
        self,
        stage: StagePort,
        *,
        workspace_xy_um: Callable[[float], FloatArray],
        stroke_um: tuple[float, float],
        click_gamma_urad: float,
        rate_hz: float = 30.0,
    ) -> None:
        if not 0 < rate_hz <= 30.0:
            raise ValueError("require 0 < rate_hz <= 30")
        self._stage = stage
        self._workspace = workspace_xy_um
        self._stroke = stroke_um
        self._period_s = 1.0 / rate_hz
        self._socket_path: Path | None = None  # viser's Unix socket, once started
        self.rate_hz = rate_hz
        self.click_gamma_urad = float(click_gamma_urad)  # where each new view starts
        self._server: viser.ViserServer | None = None
        self.views: dict[int | str, View] = {}  # by viser client id
        self._views_lock = threading.Lock()
        self._stop = threading.Event()
        self._render_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._hidden_pages: set[str] = set()  # page keys whose tab is hidden (under _views_lock)
        self._scan_path: tuple[int, FloatArray] | None = None  # the last scan started

    def show_scan(self, scan_id: int, xy_um: FloatArray) -> None:
        """Draw scan ``scan_id``'s x-y path (µm, (n, 2)) while that scan holds the stage."""
        self._scan_path = (scan_id, xy_um)

    def _active_scan(self, snap: StateSnapshot) -> tuple[int, FloatArray] | None:
        path = self._scan_path
        if path is None or snap.owner != f"run:scan-{path[0]}":
            return None
        return path

    @property
    def socket_path(self) -> Path:
        """The Unix socket viser serves on (``server.web_process.view3d.uds``): the proxy's way
        in."""
        if self._server is None or self._socket_path is None:
            raise RuntimeError("scene not started")
        return self._socket_path

    @property
    def server(self) -> viser.ViserServer:
        if self._server is None:
            raise RuntimeError("scene not started")
        return self._server

    def start(self) -> None:
        # viser prints its own loopback URL whatever ``verbose`` says; browsers must use
        # the token-checked /viser/ proxy instead, so keep that address off the console.
        # --- one door: viser on a private Unix socket, never on TCP ---
        viser_uds.install()
        path = self._socket_path = viser_uds.private_socket_path()
        viser_uds.probe_bind(path)
        host = viser_uds.host_for(path)
        with contextlib.redirect_stdout(io.StringIO()):
            self._server = viser.ViserServer(host=host, port=0, verbose=False)
        # --- end one door ---
        self._build(self._server)
        self._thread = threading.Thread(target=self._run, name="viser-scene", daemon=True)
        self._thread.start()
        log.info("3D scene: viser on %s, served to browsers at /viser/", path)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def stop_frames(self) -> None:
        """Send no more frames (the console is stopping: the pages must not be busy drawing)."""
        self._stop.set()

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
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        server.scene.on_click()(self._on_click)

    def _build_static(self, server: viser.ViserServer) -> None:
        sc = server.scene
        sc.add_cylinder("/base", 48.0, 1.0, (120, 126, 134), position=(0.0, 0.0, -0.6))
        sc.add_grid(
            "/grid", 100.0, 100.0, cell_size=5.0, section_size=25.0, position=(0.0, 0.0, 0.01)
        )
        rest = drawing.draw(Pose(0.0, 0.0, 0.0), 1.0)
        for i in range(3):
            bx, by = rest.pzt_base_mm[i]
            base = (float(bx), float(by), scene_view.Z_LINKS_MM)
            sc.add_icosphere(f"/stage/pzt_base{i + 1}", 1.0, (70, 70, 70), position=base)
            sc.add_label(f"/labels/pzt{i + 1}", f"PZT{i + 1}", position=base, anchor="top-center")
        # Jog directions at a glance: +x red, +y green, in a corner of the base.
        axes = np.array([[[-40, -40, 0.1], [-32, -40, 0.1]], [[-40, -40, 0.1], [-40, -32, 0.1]]])
        rgb = np.array([[[220, 40, 40]] * 2, [[40, 170, 60]] * 2], dtype=np.uint8)
        sc.add_line_segments("/axes", axes.astype(np.float32), rgb, thickness=0.8)
        for name, at in (("+x", (-30.0, -40.0, 0.1)), ("+y", (-40.0, -30.0, 0.1))):
            sc.add_label(f"/labels/{name}", name, position=at, anchor="center-center")

    def add_view(
        self, target: scene_view.SceneTarget, key: int | str, page_key: str | None = None
    ) -> View:
        """A viewer's moving drawing and controls in ``target`` (a client, or the server)."""
        view = View(
            target,
            workspace_xy_um=self._workspace,
            stroke_um=self._stroke,
            click_gamma_urad=self.click_gamma_urad,
            max_rate_hz=self.rate_hz,
            prefix="" if isinstance(target, viser.ClientHandle) else f"/view_{key}",
            page_key=page_key,
        )
        view.handles["gamma_from_setpoint"].on_click(
            lambda _: view.set_click_gamma(self._stage.snapshot().setpoint.gamma_urad)
        )
        with self._render_lock:
            view.render(self._stage.snapshot())
        with self._views_lock:
            # A page that reloads its view while hidden (a restart) keeps its lower rate.
            view.tab_hidden = page_key is not None and page_key in self._hidden_pages
            self.views[key] = view
        return view

    def set_tab_hidden(self, page_key: str, hidden: bool) -> list[View]:
        """A page's tab was hidden or shown: its views' rate drops or comes back; the views
        (none: no viewer of that page is connected, and nothing is remembered)."""
        with self._views_lock:
            views = [v for v in self.views.values() if v.page_key == page_key]
            if hidden and views:
                self._hidden_pages.add(page_key)
            else:
                self._hidden_pages.discard(page_key)
            for view in views:
                view.tab_hidden = hidden
        return views

    def page_views(self, page_key: str) -> list[View]:
        """The views a page's view key names (one, unless the page reloaded it just now)."""
        with self._views_lock:
            return [v for v in self.views.values() if v.page_key == page_key]

    def _on_connect(self, client: viser.ClientHandle) -> None:
        page_key = viser_uds.client_view_key(self.server, client.client_id)
        view = self.add_view(client, client.client_id, page_key)
        # The browser keeps its factor across reloads (per origin, in its localStorage).
        try:
            saved = client.local_storage.get_item(
                scene_view.STORAGE_KEY, timeout=_LOCAL_READ_TIMEOUT_S
            )
        except (RuntimeError, TimeoutError) as exc:
            log.info("viewer %d: no saved exaggeration (%s)", client.client_id, exc)
            saved = None
        if saved is not None:
            with contextlib.suppress(ValueError):
                view.set_exaggeration(float(saved))
                view.handles["factor"].value = view.exaggeration
        view.on_factor_change = lambda k: client.local_storage.set_item(
            scene_view.STORAGE_KEY, f"{k:g}"
        )

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            view = self.views.pop(client.client_id, None)
            key = None if view is None else view.page_key
            if key is not None and not any(v.page_key == key for v in self.views.values()):
                self._hidden_pages.discard(key)

    # --- clicks ---------------------------------------------------------------------

    def _on_click(self, event: viser.SceneClickEvent) -> None:
        hit = drawing.ray_to_plane_mm(event.ray_origin, event.ray_direction, Z_CLICK_MM)
        view = self.views.get(event.client.client_id) if event.client is not None else None
        if hit is None or view is None or event.client is None:
            return
        who = viser_uds.client_identity(self.server, event.client.client_id)
        outcome = self.click(hit, view, SOURCE if who is None else f"{who}#{SOURCE}")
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

    def click(
        self, point_mm: tuple[float, float], view: View, source: str = SOURCE
    ) -> ClickOutcome:
        """Set the x-y setpoint from a base-plane point (mm), through the view's drawn factor.

        The pose is dry-run checked first; an unreachable one is refused, naming the
        limiting actuator, nothing is sent to the stage, and the refusal is logged as an
        event, so every page's log and message bar show it.
        """
        pose = view.click_pose(point_mm)
        stage = self._stage
        why = refusal_text(stage.check(pose))
        if why is None:
            try:
                stage.call_blocking(ops.MOVE, ops.MoveArgs(pose, source))
            except StageError as exc:  # the loop's own refusal: halted, faulted, held by a run
                why = str(exc) or type(exc).__name__
        if why is None:
            return ClickOutcome(pose, None)
        log.info("click at %s refused: %s", pose, why)
        with contextlib.suppress(StageError):  # the stage away: the click's answer still says it
            stage.call_blocking(ops.NOTE_REFUSAL, ops.RefusalArgs(source, why, pose))
        return ClickOutcome(pose, why)

    # --- rendering ------------------------------------------------------------------

    def _drop_departed(self) -> None:
        """Forget the views of browsers that left (their disconnect callback may lag)."""
        server = self._server
        if server is None:
            return
        connected = server.get_clients()
        with self._views_lock:
            for key in [k for k in self.views if isinstance(k, int) and k not in connected]:
                del self.views[key]

    def render(self, force: bool = False) -> int:
        """Push a frame to every view that is due (all views with ``force``); how many."""
        self._drop_departed()
        with self._views_lock:
            views = list(self.views.items())
        now = time.monotonic()
        sent = 0
        with self._render_lock:
            snap = self._stage.snapshot()
            scan = self._active_scan(snap)
            for key, view in views:
                view.scan_path_um = scan
                if not (force or view.due(now)):
                    continue
                try:
                    sent += view.render(snap)
                # Its browser left between the copy and the frame (viser raises, or warns,
                # which the tests' warnings-as-errors turn into an exception).
                except (RuntimeError, UserWarning) as exc:
                    log.debug("viewer %s dropped: %s", key, exc)
                    with self._views_lock:
                        self.views.pop(key, None)
        return sent


def start_scene(stage: StagePort, settings: Settings) -> StageScene:
    """The scene of the stage (``server.wire.port.StagePort``), on a private Unix socket.

    The workspace outline uses the kinematics in force (a calibration redraws it) and the
    stage's stroke, exactly as ``GET /api/workspace`` does; clicks start at the γ where
    the x-y section is widest.
    """
    stroke = stage.info.stroke
    g_lo, g_hi = workspace.extremes(stage.kinematics, stroke).gamma_urad
    scene = StageScene(
        stage,
        workspace_xy_um=lambda g: workspace.section_xy_um(stage.kinematics, stroke, g),
        stroke_um=(stroke.min_um, stroke.max_um),
        click_gamma_urad=round(0.5 * (g_lo + g_hi), 1),
        rate_hz=min(30.0, float(settings.ws_hz)),
    )
    scene.start()
    return scene
