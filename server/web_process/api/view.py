"""``/api/view/{key}``: one page's own 3D view, found by the view key the page loaded it with.

A page loads its view from ``/viser/v/<key>/`` (``server.web_process.view3d.proxy``) with a
random key of
its own, and tells the server here when its tab is hidden or shown, so that viewer's rate
drops while nobody can see it and comes back at once, with no reload. The key routes
only: it changes nothing but that viewer's own frame rate.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Request
from pydantic import BaseModel, ConfigDict, Field

from server.web_process.view3d.proxy import VIEW_KEY_PATTERN
from server.web_process.view3d.scene import StageScene
from server.web_process.view3d.view import HIDDEN_TAB_RATE_HZ, View

router = APIRouter(prefix="/api/view", tags=["3D view"])

ViewKey = Annotated[str, Path(pattern=VIEW_KEY_PATTERN, description="the page's view key")]


class TabIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    hidden: bool = Field(description="the page's tab is hidden (document.hidden)")


class ViewOut(BaseModel):
    key: str
    viewers: int = Field(description="connected viewers of this page (1, or 2 during a reload)")
    tab_hidden: bool
    paused: bool = Field(description="paused from the view's own panel")
    rate_hz: float = Field(description="the rate chosen in the view's panel")
    effective_rate_hz: float = Field(
        description=f"frames/s it gets now: at most {HIDDEN_TAB_RATE_HZ:g} while hidden"
    )
    frames: int = Field(description="frames sent to it so far")
    exaggeration: float = Field(description="the deflection factor this viewer asked for")
    drawn_factor: float = Field(description="the factor its last frame used (reach-limited)")


def _scene(request: Request) -> StageScene:
    scene: StageScene | None = getattr(request.app.state, "scene", None)
    if scene is None:  # no viewer can be connected: the same answer as for an unknown key
        raise HTTPException(404, "no 3D viewer is connected: the 3D view is off (view3d)")
    return scene


def _out(key: str, views: list[View]) -> ViewOut:
    if not views:
        raise HTTPException(404, f"no 3D viewer of page {key} is connected")
    v = views[-1]  # the newest, after a reload
    return ViewOut(key=key, viewers=len(views), tab_hidden=v.tab_hidden, paused=v.paused,
                   rate_hz=v.rate_hz, effective_rate_hz=v.effective_rate_hz,
                   frames=v.frames, exaggeration=v.exaggeration,
                   drawn_factor=v.drawn_factor)  # fmt: skip


@router.get("/{key}", responses={404: {"description": "no viewer of that page connected"}})
async def get_view(key: ViewKey, request: Request) -> ViewOut:
    """This page's viewer: its rates, pause and tab state."""
    return _out(key, _scene(request).page_views(key))


@router.put("/{key}", responses={404: {"description": "no viewer of that page connected"}})
async def put_view(key: ViewKey, body: TabIn, request: Request) -> ViewOut:
    """The page's tab was hidden or shown: its viewer's rate drops, or comes back."""
    return _out(key, _scene(request).set_tab_hidden(key, body.hidden))
