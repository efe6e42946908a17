"""Calibration versions in the data directory, and the kinematics' form on the process link.

``data/calibrations/NNNN.json`` holds one applied model each (its ``sim.models`` JSON, who
applied it, when, and the fit's held-out validation if it came from one);
``data/calibrations/active`` names the version in force, or ``eq5`` for the paper's
constant Jacobian. The stage process writes them (it applies calibrations); the web process
only reads them, for ``GET /api/calibration``. Every write is a whole-file replace, so a
reader never sees half a file and a crash never leaves one.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sim.kinematics import StageKinematics
from sim.probes import ProbeGeometry

log = logging.getLogger(__name__)

EQ5: Literal["eq5"] = "eq5"
Version = int | Literal["eq5"]
_FILE = re.compile(r"^(\d{4,})\.json$")
ACTIVE_FILE = "active"


class CalibrationStore:
    """The versions under ``root`` (``<data_dir>/calibrations``)."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def versions(self) -> list[int]:
        if not self.root.is_dir():
            return []
        found = (_FILE.match(p.name) for p in self.root.iterdir())
        return sorted(int(m.group(1)) for m in found if m is not None)

    def path(self, version: int) -> Path:
        return self.root / f"{version:04d}.json"

    def load(self, version: int) -> dict[str, Any]:
        """One version's document; KeyError when there is no such version."""
        try:
            doc: dict[str, Any] = json.loads(self.path(version).read_text())
        except FileNotFoundError:
            raise KeyError(f"no calibration version {version}") from None
        return doc

    def save(self, model: dict[str, Any], source: str, validation: dict[str, Any] | None) -> int:
        """Store a new version (the next number); returns it."""
        version = max(self.versions(), default=0) + 1
        doc = {"version": version, "model": model, "source": source,
               "created_s": time.time(), "validation": validation}  # fmt: skip
        _write(self.path(version), json.dumps(doc, indent=1, allow_nan=False))
        return version

    def active(self) -> Version:
        """The version in force; eq. 5 when none was applied (or the marker is unreadable)."""
        try:
            text = (self.root / ACTIVE_FILE).read_text().strip()
        except FileNotFoundError:
            return EQ5
        if text == EQ5:
            return EQ5
        if text.isdigit():
            return int(text)
        log.error("calibration marker %s unreadable (%r): eq. 5", self.root / ACTIVE_FILE, text)
        return EQ5

    def set_active(self, version: Version) -> None:
        _write(self.root / ACTIVE_FILE, f"{version}\n")

    def history(self) -> list[dict[str, Any]]:
        """Every version's summary, oldest first (the model itself: ``load``)."""
        out = []
        for v in self.versions():
            try:
                doc = self.load(v)
            except (KeyError, ValueError) as exc:
                log.error("calibration version %d unreadable: %s", v, exc)
                continue
            model = doc.get("model") or {}
            out.append({"version": v, "kind": model.get("kind"), "source": doc.get("source"),
                        "created_s": doc.get("created_s"),
                        "validation": doc.get("validation")})  # fmt: skip
        return out


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def kinematics_to_wire(kin: StageKinematics) -> dict[str, Any]:
    """The kinematics object as JSON for the web process: J, probes and the model."""
    return {"jacobian": kin.jacobian.tolist(), "probes": asdict(kin.probes),
            "model": kin.model_dict()}  # fmt: skip


def kinematics_from_wire(kin: dict[str, Any]) -> StageKinematics:
    probes = kin["probes"]
    geometry = ProbeGeometry(
        points_mm=tuple(tuple(p) for p in probes["points_mm"]),
        normals=tuple(tuple(n) for n in probes["normals"]),
        gaps_um=tuple(probes["gaps_um"]),
    )
    if kin.get("model") is not None:
        return StageKinematics.from_model_dict(kin["model"], geometry)
    return StageKinematics.from_jacobian(np.asarray(kin["jacobian"]), geometry)
