"""The controller's tunable parameters: read, changed between two ticks, kept on disk.

``GET/PUT /api/controller`` come here through the wire. A change follows the rules motion
follows: only the operator in control (or the first to act while nobody is) may make it,
never while a run holds the stage, and every change is an event. It is validated whole by
``sim.controller_config.ControllerConfig`` (each parameter's physical bounds, the discrete
closed-loop poles against a plant model no request can change) before anything else; then
it is written to ``controller.json`` of the data directory, and only then put in force: a
change that cannot be recorded is not made. A restarted stage process reads it back.
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any

from server.common.store import StorageError
from server.stage_process.control import Control
from server.stage_process.loop import ControlLoop
from sim.controller_config import READ_ONLY_FIELDS, ControllerConfig

log = logging.getLogger(__name__)

READ_ONLY_PARAMETERS = READ_ONLY_FIELDS


class Parameters:
    """The parameters of ``loop``'s controller, persisted at ``path`` (None: not kept)."""

    def __init__(self, loop: ControlLoop, control: Control, path: Path | None) -> None:
        self._loop = loop
        self._control = control
        self._path = path

    def current(self) -> dict[str, Any]:
        """Every parameter of the controller, unit-suffixed (``ControllerConfig.to_dict``)."""
        return self._loop.controller.config.to_dict()

    def configure(self, changes: dict[str, Any], source: str) -> dict[str, Any]:
        """Change gains, shaping, filter, tolerance or window between two ticks.

        Raises ValueError for an unknown, read-only, non-finite or unstable set (the
        discrete closed-loop poles are checked by ``ControllerConfig``); nothing changes then.
        """
        fixed = sorted(READ_ONLY_PARAMETERS & set(changes))
        if fixed:
            raise ValueError(
                f"{', '.join(fixed)}: set by the stage, a calibration or the plant model the "
                "stability check judges against, not here"
            )
        for key, value in changes.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key} must be a number")
            if not math.isfinite(value):
                raise ValueError(f"{key} must be finite")
        loop, ctl, gate = self._loop, self._loop.controller, self._loop.gate
        with gate.lock:  # refused before anything is written, as a move would be
            gate.may_act(source)
        config = ControllerConfig.from_dict(changes, base=ctl.config)
        before = ctl.config
        self._save(config)  # storage first: StorageError (503) and nothing changes
        try:
            with loop.between_ticks(), gate.lock:
                gate.may_act(source)  # a run that started meanwhile keeps its parameters
                took = gate.take_if_free(source)
                ctl.configure(config)
        except Exception:
            self._save(before)
            raise
        self._control.announce(took, None, source, forced=False)
        loop.bus.publish("controller", source, changes=changes)
        return config.to_dict()

    def load(self) -> None:
        """The saved changes, applied at start-up; a file that cannot be used is named."""
        if self._path is None or not self._path.is_file():
            return
        ctl = self._loop.controller
        try:
            saved = json.loads(self._path.read_text())
            changes = {k: v for k, v in saved.items() if k not in READ_ONLY_PARAMETERS}
            ctl.configure(ControllerConfig.from_dict(changes, base=ctl.config))
        except (OSError, ValueError, TypeError) as exc:
            log.error("ignoring saved controller parameters %s: %s", self._path, exc)

    def _save(self, config: ControllerConfig) -> None:
        """Write ``config``'s tunable part, whole or not at all; StorageError if it cannot."""
        if self._path is None:
            return
        kept = {k: v for k, v in config.to_dict().items() if k not in READ_ONLY_PARAMETERS}
        tmp = self._path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps(kept, indent=1))
            os.replace(tmp, self._path)
        except OSError as exc:
            raise StorageError(f"the controller's parameters cannot be saved ({exc}): "
                               "nothing was changed") from exc  # fmt: skip
