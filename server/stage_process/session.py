"""``sim.engine``'s StageSession on the console's control loop, on any backend.

It calls only the stage console's public API (``server.stage_process.console``), as a lab
script would:
on the virtual clock a wait steps the loop itself (fast), on the wall clock the loop's
thread does (the GCS emulator, real hardware). A cancel, a halt or a fault ends the
protocol at its next wait, with the error that says which.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import numpy as np

from server.common.columns import COLUMNS
from server.common.errors import FaultError
from server.common.snapshot import StateSnapshot
from sim.controller import LoopMode
from sim.engine import PoseMap, Reading, Series, Triple
from sim.types import Pose
from sim.workspace import StrokeRange

if TYPE_CHECKING:
    from server.stage_process.console import StageConsole

_POSE = ("x_um", "y_um", "gamma_urad")
_RECORDED = (
    "t_s", *(f"true_{f}" for f in _POSE), *(f"measured_{f}" for f in _POSE),
    *(f"strain_{p}_um" for p in ("l1", "l2", "l3")), "on_target_bool",
)  # fmt: skip
_MARGIN_S = 5.0  # wall time a wait may take beyond its loop time (a slow link, a busy CPU)


class CancelledError(Exception):
    """The run was cancelled by request."""


class LoopSession:
    """The protocols' operations on ``loop``, commanding as ``source``."""

    def __init__(
        self, loop: StageConsole, source: str, cancel: threading.Event | None = None
    ) -> None:
        missing = [c for c in _RECORDED if c not in COLUMNS]
        if missing:  # the recorder's layout changed: fail loudly, not with wrong columns
            raise RuntimeError(f"recorder has no columns {missing}")
        self._loop = loop
        self._source = source
        self._cancel = cancel if cancel is not None else threading.Event()
        tol = loop.controller_parameters()
        self._tolerance = (
            float(tol["tolerance_x_um"]),
            float(tol["tolerance_y_um"]),
            float(tol["tolerance_gamma_urad"]),
        )

    @property
    def stroke(self) -> StrokeRange:
        return self._loop.stage.info.stroke

    @property
    def kinematics(self) -> PoseMap:
        """The applied model's exact forward map (a calibration's, else eq. 5's J), so
        the points a protocol draws are reachable with what the controller inverts."""
        return self._loop.kinematics.exact

    @property
    def tolerance(self) -> Triple:
        return self._tolerance

    def _stop(self, s: StateSnapshot) -> bool:
        return self._cancel.is_set() or s.halted or s.fault is not None

    def _raise_if_stopped(self) -> StateSnapshot:
        snap = self._loop.snapshot()
        if snap.fault is not None:
            raise FaultError(snap.fault)
        if snap.halted:
            raise FaultError("halted")
        if self._cancel.is_set():
            raise CancelledError("cancelled by request")
        return snap

    def set_mode(self, mode: LoopMode) -> None:
        self._raise_if_stopped()
        self._loop.set_mode(mode, self._source)
        self._loop.wait_until(lambda s: s.mode == mode or self._stop(s), _MARGIN_S)
        self._raise_if_stopped()

    def move(self, pose: Pose) -> int:
        self._raise_if_stopped()
        move_id = self._loop.request_move(pose, self._source)
        # the move is applied at the loop's next tick: wait for it, so a read after is of it
        self._loop.wait_until(lambda s: s.move_id >= move_id or self._stop(s), _MARGIN_S)
        self._raise_if_stopped()
        return move_id

    def wait_on_target(self, move_id: int, timeout_s: float) -> bool:
        def done(s: StateSnapshot) -> bool:
            return (s.move_id >= move_id and s.on_target) or self._stop(s)

        settled = self._loop.wait_until(done, timeout_s)
        snap = self._raise_if_stopped()
        return settled and snap.on_target

    def dwell(self, t_s: float) -> None:
        """Let t_s of the stage's time pass (its readings' clock)."""
        end_s = self._loop.snapshot().t_s + t_s - 1e-9
        self._loop.wait_until(lambda s: s.t_s >= end_s or self._stop(s), t_s + _MARGIN_S)
        if self._raise_if_stopped().t_s < end_s:
            raise FaultError(f"the stage's clock did not advance {t_s:g} s within the margin")

    def read(self) -> Reading:
        s = self._raise_if_stopped()
        return Reading(s.t_s, s.measured, s.true, s.strain_um, s.on_target, s.mode)

    def record(self, t_s: float) -> Series:
        """The loop's recorder over the next t_s: a row per tick."""
        since_s = self._loop.snapshot().t_s
        self.dwell(t_s)
        names, rows = self._loop.recorder_window(since_s, None, list(_RECORDED))
        col = {n: rows[:, i] for i, n in enumerate(names)}
        measured = np.column_stack([col[f"measured_{f}"] for f in _POSE])
        true = np.column_stack([col[f"true_{f}"] for f in _POSE])
        if np.all(np.isnan(true)):  # hardware: the probes are the best pose there is
            true = measured
        strain = np.column_stack([col[f"strain_{p}_um"] for p in ("l1", "l2", "l3")])
        return Series(col["t_s"], true, measured, strain, col["on_target_bool"])
