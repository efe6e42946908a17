"""The twin's model and running statistics on the compiled kernel (``sim.twin.kernel``).

``CompiledTwin`` packs a ``TwinModel`` (and a ``Detector``'s whitening, thresholds and
CUSUM reference) into the kernel's parameter vector and carries its state between
batches; ``step`` returns the same ``Residuals`` as ``TwinModel.step`` and the kernel's
rows, which the detector reads: its sliding sums, CUSUMs and the gain tests' sums.
Without numba (or with ``compiled=False``) the same kernel runs as plain Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.models import QuadraticModel
from sim.twin import kernel as kn
from sim.twin.detect import Detector
from sim.twin.model import (
    GAUGE_DEADBAND_UM,
    OFF_GRID_GAIN,
    PROBE_LAGS,
    Residuals,
    TwinModel,
    check_rows,
)
from sim.types import FloatArray

COMPILED = kn.rows_compiled is not kn.rows_interpreted


def pack(model: TwinModel, detector: Detector | None) -> tuple[FloatArray, FloatArray]:
    """The kernel's parameters and their offsets (``kernel.F_*``, ``kernel.I_*``)."""
    kin, nm, rmap = model.kinematics.exact, model.noise, model.residual_map
    pm = model.probe_map
    quad = kin.quadratic if isinstance(kin, QuadraticModel) else np.zeros((3, 6))
    parts: list[NDArray[np.floating[Any]]] = [
        model.servo.lag.ravel(), nm.gauge_blur.ravel(), nm.gauge_sigma_um,
        pm._linear.T.ravel(), quad.ravel(), pm.normals.ravel(), pm.perp.ravel(), pm.n_dot_p,
        pm.stand_off_um, pm.perp_q, pm.rest_inverse.ravel(), rmap.coef.ravel(), nm.probe_blur,
    ]  # fmt: skip
    if detector is not None:
        th = detector.thresholds
        v = pm.probe_per_actuator.T  # row i: actuator i's signature direction v_i
        qv = v @ detector.inv_cov  # row i: Q v_i (Q symmetric)
        vqv = np.einsum("ij,ij->i", qv, v)
        actuators = np.concatenate([v.ravel(), qv.ravel(), vqv])
        parts += [detector.whiten.ravel(), detector.matched.ravel(), detector.step_limits,
                  detector.inv_cov.ravel(), actuators, np.array(th.drift_allowance),
                  np.array(th.drift)]  # fmt: skip
    else:
        parts += [np.zeros(9), np.zeros(9), np.ones(4), np.zeros(9), np.zeros(21), np.zeros(6),
                  np.ones(6)]  # fmt: skip
    scalars = [rmap.center_um, rmap.scale_um, GAUGE_DEADBAND_UM, model.servo.period_s,
               OFF_GRID_GAIN]  # fmt: skip
    off = np.zeros(kn.N_OFF)
    at = len(scalars)
    for i, part in enumerate(parts):
        off[i] = at
        at += part.size
    window = detector.thresholds.step_window if detector is not None else 1
    off[kn.I_TAPS :] = (model.servo.taps, rmap.coef.shape[0], rmap.order, PROBE_LAGS, window,
                        detector is not None, isinstance(kin, QuadraticModel),
                        model.servo.memory)  # fmt: skip
    par = np.concatenate([np.array(scalars, dtype=np.float64), *parts])
    return par, off


class CompiledTwin:
    """A ``TwinModel`` (and a ``Detector``'s running sums) on the compiled kernel."""

    def __init__(
        self, model: TwinModel, detector: Detector | None = None, compiled: bool = True
    ) -> None:
        self._rows = kn.rows_compiled if compiled else kn.rows_interpreted
        self.model = model
        self.par, self.off = pack(model, detector)
        window = int(self.off[kn.I_W])
        self.state = np.zeros(kn.state_size(model.servo.memory, PROBE_LAGS, window))
        self._started = kn.state_offsets(model.servo.memory, PROBE_LAGS, window)[10]

    def take_memory(self, other: CompiledTwin) -> None:
        """The servo's and the gauges' memory of ``other`` (the same model): this twin
        goes on from where that one stopped, its tests' sums empty."""
        o = kn.state_offsets(self.model.servo.memory, PROBE_LAGS, int(self.off[kn.I_W]))
        self.state[: o[4]] = other.state[: o[4]]
        self.state[self._started] = other.state[other._started]

    def reset(self) -> None:
        """Forget the servo's and the gauges' memory: the next row starts at rest."""
        self.state[self._started] = 0.0

    def step(
        self, t_s: FloatArray, targets_um: FloatArray, gauges_um: FloatArray, probes_um: FloatArray
    ) -> tuple[Residuals, FloatArray]:
        """``TwinModel.step``, and the kernel's rows (``kernel.N_OUT`` columns)."""
        t, targets, gauges, probes = check_rows(t_s, targets_um, gauges_um, probes_um)
        return self.step_rows(np.concatenate([t[:, None], targets, gauges, probes], axis=1))

    def step_rows(
        self, rows: FloatArray, out: FloatArray | None = None
    ) -> tuple[Residuals, FloatArray]:
        """``step`` of rows (N, 10: t_s, targets, gauges, probe gaps) already checked
        finite, the kernel's rows into ``out`` if given."""
        if out is None:
            out = np.empty((rows.shape[0], kn.N_OUT))
        t, targets = np.ascontiguousarray(rows[:, 0]), np.ascontiguousarray(rows[:, 1:4])
        gauges, probes = np.ascontiguousarray(rows[:, 4:7]), np.ascontiguousarray(rows[:, 7:10])
        self._rows(t, targets, gauges, probes, self.par, self.off, self.state, out)
        res = Residuals(
            t_s=t, gauge_um=out[:, 0:3], probe_um=out[:, 9:12], pose=out[:, 20:23],
            gauge_var_um2=out[:, 3:6], probe_scale=out[:, 12], predicted_gauge_um=out[:, 6:9],
            displacement_um=out[:, 13:16], gauges_um=gauges,
        )  # fmt: skip
        return res, out
