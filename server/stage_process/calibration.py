"""Calibrations in force: a model applied to control, reachability and the pose maps at
once, between two ticks, and kept as versions in the data directory.

The kinematics object (Jacobian, exact model, probe transform) is the one every part of
the console reads; applying a calibration replaces it and the controller's model together,
or not at all. A model is judged first by what it would do over the stroke
(``sim.model_fitness``: the gain the stage would answer its feed-forward with, its exact
inverse's round trip), then by the setpoints it must reach (naming the PZT and the limit),
then recorded, and only then put in force: a change that cannot be recorded is not made.
Versions live in ``data/calibrations`` (``server.common.calibrations``); the active one is
applied again when the stage process starts.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from server.common.calibrations import EQ5, CalibrationStore, Version, kinematics_to_wire
from server.common.errors import CalibrationError, LimitError
from server.common.store import StorageError
from server.stage_process.loop import ControlLoop
from sim.controller import Model
from sim.kinematics import StageKinematics
from sim.model_fitness import judge
from sim.models import LinearModel, model_from_dict
from sim.paper import JACOBIAN_EXPERIMENTAL
from sim.types import FloatArray, Pose
from sim.workspace import StrokeRange

log = logging.getLogger(__name__)

T = TypeVar("T")
_EQ5 = np.asarray(JACOBIAN_EXPERIMENTAL, dtype=np.float64)  # the stage a model must control


class Calibration:
    """The calibration of ``loop``, its versions under ``root`` (None: none are kept)."""

    def __init__(self, loop: ControlLoop, root: Path | None) -> None:
        self._loop = loop
        self._store = None if root is None else CalibrationStore(root)

    def apply(
        self, model_dict: Any, source: str, validation: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """Apply a model (``sim.models`` JSON) to control, reachability and the pose maps.

        ValueError for a bad model, LimitError when the present setpoint is out of stroke
        with it; nothing changes then. Stored as a new version, which becomes active.
        """
        model = self._fit(model_dict)
        store = self._versions()
        self._check_swap(model, source)
        previous = store.active()
        version = self._record(lambda: store.save(model.to_dict(), source, validation))
        self._record(lambda: store.set_active(version))
        self._swap_or_restore(model, source, previous)
        return self._announce(version, model, source)

    def revert(self, version: Version, source: str) -> dict[str, Any]:
        """Make an earlier version (or ``"eq5"``) active again; KeyError: no such version."""
        store = self._versions()
        model = self._stored(store, version)
        self._judge(model)
        self._check_swap(model, source)
        previous = store.active()
        self._record(lambda: store.set_active(version))
        self._swap_or_restore(model, source, previous)
        return self._announce(version, model, source)

    def in_force(self) -> dict[str, Any]:
        """The kinematics object in force (``server.common.calibrations.kinematics_to_wire``)."""
        loop = self._loop
        return {**kinematics_to_wire(loop.kinematics), "version": loop.kinematics_version}

    def load(self) -> None:
        """The active version at start-up (a restarted stage process keeps its calibration)."""
        store, loop = self._store, self._loop
        if store is None or store.active() == EQ5:
            return
        try:
            model = self._stored(store, store.active())
            config = replace(loop.controller.config, jacobian=_linear_part(model))
            loop.controller.configure(config, model)
        except (KeyError, ValueError, OSError) as exc:
            log.error("active calibration not applied, eq. 5 in force: %s", exc)
            return
        loop.kinematics = StageKinematics.from_model(model, loop.kinematics.probes)

    def _fit(self, model_dict: Any) -> Model:
        """The model, if it is one that can control this stage over its stroke; else
        CalibrationError (409), naming where and why it cannot (the shape of the document
        is the API's to check, 422)."""
        with np.errstate(all="raise"):
            try:
                model = model_from_dict(model_dict)
            except FloatingPointError as exc:
                raise CalibrationError(f"the model's numbers overflow: {exc}") from None
            except ValueError as exc:  # well formed (the API checks shapes) but unusable
                raise CalibrationError(f"this model cannot be used: {exc}") from None
        self._judge(model)
        return model

    def _judge(self, model: Model) -> None:
        loop = self._loop
        config = loop.controller.config
        with np.errstate(all="ignore"):  # a model of absurd size is judged, not warned of
            unfit = judge(model, config.stroke, _EQ5, config.mismatch_ratio)
        if unfit is not None:
            raise CalibrationError(f"this model cannot control the stage: {unfit.describe()}")

    def _check_swap(self, model: Model, source: str) -> None:
        """Who may change the model, and the setpoints it must reach: as the swap will ask,
        before anything is written (the swap asks again, between two ticks)."""
        loop = self._loop
        kin = StageKinematics.from_model(model, loop.kinematics.probes)
        with loop.gate.lock:
            loop.gate.may_act(source)
            _reachable(kin, loop.controller.config.stroke, (loop.controller.setpoint,
                                                            loop.gate.commanded))  # fmt: skip

    @staticmethod
    def _record(write: Callable[[], T]) -> T:
        """A write to the calibration store; StorageError (503) if it cannot be made."""
        try:
            return write()
        except OSError as exc:
            raise StorageError(f"the calibration cannot be recorded ({exc}): nothing was "
                               "changed") from exc  # fmt: skip

    def _swap_or_restore(self, model: Model, source: str, previous: Version) -> None:
        """The swap; if it is refused after all (a run started, a setpoint moved), the
        store's active version goes back to what it was, so the record matches the force."""
        try:
            self._swap(model, source)
        except Exception:
            with contextlib.suppress(OSError):
                self._versions().set_active(previous)
            raise

    def _versions(self) -> CalibrationStore:
        if self._store is None:
            raise ValueError("this console keeps no calibrations (no data directory)")
        return self._store

    @staticmethod
    def _stored(store: CalibrationStore, version: Version) -> Model:
        if version == EQ5:
            return LinearModel(StageKinematics.default().jacobian)
        return model_from_dict(store.load(int(version))["model"])

    def _swap(self, model: Model, source: str) -> None:
        """Controller and kinematics replaced at once, between two ticks, or not at all."""
        loop = self._loop
        gate, ctl = loop.gate, loop.controller
        kin = StageKinematics.from_model(model, loop.kinematics.probes)
        config = replace(ctl.config, jacobian=kin.jacobian)
        with loop.between_ticks(), gate.lock:
            gate.may_act(source)  # never under a run: it would change mid-protocol
            _reachable(kin, config.stroke, (ctl.setpoint, gate.commanded))
            ctl.configure(config, model)
            loop.kinematics = kin
            loop.kinematics_version += 1  # published by the next tick, with its targets

    def _announce(self, version: Version, model: Model, source: str) -> dict[str, Any]:
        loop = self._loop
        loop.bus.publish("calibration", source, version=version, model_kind=model.kind,
                         kinematics_version=loop.kinematics_version)  # fmt: skip
        return {"active": version, "kinematics_version": loop.kinematics_version,
                "model": model.to_dict()}  # fmt: skip


def _reachable(kin: StageKinematics, stroke: StrokeRange, poses: tuple[Pose, ...]) -> None:
    """LimitError naming the PZT when one of the setpoints is out of stroke with ``kin``."""
    for pose in poses:
        reach = kin.check(stroke, pose)
        if not reach.reachable:
            worst = reach.limiting
            detail = worst.describe() if worst is not None else "unreachable"
            raise LimitError(
                f"the setpoint is unreachable with this calibration: {detail}", reach.violations
            )


def _linear_part(model: Model) -> FloatArray:
    return model.jacobian if isinstance(model, LinearModel) else model.linear
