"""Saved positions: named poses kept on the server, shared by every page and script.

One JSON file in the data directory (``positions.json``), replaced atomically on every
change (a temporary file, then ``os.replace``), so a crash leaves the old list or the new
one, never half of either. Saving needs no control (it moves nothing); going to a saved
position is an ordinary ``POST /api/move``, admitted like any other.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException
from fastapi import Path as PathParam
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from server.common.run_specs import PoseIn
from server.common.store import StorageError
from server.web_process.api.deps import ClientDep, SettingsDep
from server.web_process.api.schemas import AckOut

router = APIRouter(prefix="/api/positions", tags=["positions"])

FILE_NAME = "positions.json"
MAX_POSITIONS = 100
# A word character first and last, then words, spaces and a little punctuation: a name
# reads as a label on a button and travels in a URL path.
NAME_PATTERN = r"^\w(?:[\w .()+-]{0,38}[\w.()+-])?$"
Name = Annotated[str, PathParam(pattern=NAME_PATTERN, description="1-40 characters")]

_LOCK = threading.Lock()  # one read-modify-write at a time (requests run in a thread pool)


class PositionOut(BaseModel):
    name: str
    x_um: float
    y_um: float
    gamma_urad: float
    saved_by: str = Field(description="who saved it (the event log's source)")
    saved_s: float = Field(description="when, Unix time")


_NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"description": "no position of that name"}}
_FULL: dict[int | str, dict[str, Any]] = {
    409: {"description": f"already {MAX_POSITIONS} positions saved"}
}


def _path(data_dir: Path) -> Path:
    return data_dir / FILE_NAME


def _read(path: Path) -> list[dict[str, Any]]:
    """The saved list, oldest first; empty when nothing was ever saved."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise StorageError(f"cannot read the saved positions ({path}): {exc}") from exc
    try:
        doc = json.loads(text)
        rows = doc["positions"]
        return [PositionOut.model_validate(r).model_dump() for r in rows]
    except (ValueError, KeyError, TypeError) as exc:
        raise StorageError(f"the saved positions file {path} is not readable: {exc}") from exc


def _write(path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps({"positions": rows}, indent=1), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise StorageError(f"cannot save the positions ({path}): {exc}") from exc


def _save(path: Path, row: dict[str, Any]) -> dict[str, Any]:
    with _LOCK:
        rows = _read(path)
        others = [r for r in rows if r["name"] != row["name"]]
        if len(others) >= MAX_POSITIONS:
            raise HTTPException(409, f"at most {MAX_POSITIONS} saved positions: forget one first")
        if len(others) == len(rows):
            rows = [*rows, row]
        else:  # replaced where it was, so the list keeps its order
            rows = [row if r["name"] == row["name"] else r for r in rows]
        _write(path, rows)
    return row


def _forget(path: Path, name: str) -> None:
    with _LOCK:
        rows = _read(path)
        kept = [r for r in rows if r["name"] != name]
        if len(kept) == len(rows):
            raise HTTPException(404, f"no saved position named {name!r}")
        _write(path, kept)


@router.get("", response_model=list[PositionOut])
async def list_positions(settings: SettingsDep) -> list[dict[str, Any]]:
    """Every saved position, oldest first."""
    return await run_in_threadpool(_read, _path(settings.data_dir))


@router.put("/{name}", response_model=PositionOut, responses=_FULL)
async def save_position(
    name: Name, body: PoseIn, settings: SettingsDep, client: ClientDep
) -> dict[str, Any]:
    """Save (or replace) the pose under ``name``."""
    row = {**body.model_dump(), "name": name, "saved_by": client, "saved_s": time.time()}
    return await run_in_threadpool(_save, _path(settings.data_dir), row)


@router.delete("/{name}", response_model=AckOut, responses=_NOT_FOUND)
async def forget_position(name: Name, settings: SettingsDep) -> AckOut:
    """Forget the position saved under ``name``."""
    await run_in_threadpool(_forget, _path(settings.data_dir), name)
    return AckOut(message=f"forgot {name}")
