"""The twin's calibration at connect: what normal operation looks like on this stage.

From a window of rows recorded in normal operation (random moves over the workspace,
either loop mode) it identifies, in order:

1. the servo's step response (``sim.twin.servo.identify``);
2. the residual map: the probe residual at rest through the applied kinematics, fitted
   by ridge least squares on monomials of the gauges (``sim.twin.model.ResidualMap``);
3. the noise at rest: each gauge residual's variance, the probes' 3 x 3 covariance;
4. the blur: how much more the residuals vary while the stage moves, as a variance
   linear in the squared changes of the last few ticks (least squares with the
   coefficients kept ≥ 0), then widened by the smallest factor that brings the upper
   ``tail`` quantile of the moving samples' normalised squares down to the χ² quantile
   at rest: the model's error during a move is not Gaussian, and the tests must not
   take its tail for a fault.

The tests' thresholds follow from these and the false-alarm rates (``sim.twin.detect``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from sim.kinematics import StageKinematics
from sim.twin import stats
from sim.twin.model import (
    PROBE_LAGS,
    NoiseModel,
    ResidualMap,
    Residuals,
    TwinModel,
    gauge_changes,
)
from sim.twin.servo import ServoModel, identify
from sim.types import FloatArray

REST_TARGET_UM = 1e-3  # a target that changed less than this in the servo's memory is at rest
REST_GAUGE_UM = 0.02  # likewise the gauges (their noise changes them by ~3 nm a tick)
MIN_REST_ROWS = 2000  # the map and the noise need this many rows at rest
_RIDGE = 1e-6  # relative to the normal matrix's mean diagonal
_TAIL = 1e-3
_REWEIGHTS = 4


@dataclass(frozen=True)
class Calibration:
    """What ``calibrate`` found, and the window it found it in."""

    servo: ServoModel
    residual_map: ResidualMap
    noise: NoiseModel
    rate_hz: float  # the rows' rate
    duration_s: float
    rest_points: int  # stretches at rest of 20 ms or more: how much of the map was seen

    def model(self, kinematics: StageKinematics) -> TwinModel:
        """A twin with these parameters on ``kinematics``."""
        return TwinModel(kinematics, self.servo, self.residual_map, self.noise)


def rest_points(rest: NDArray[np.bool_], min_rows: int) -> int:
    """How many runs of at least ``min_rows`` consecutive True there are in ``rest``."""
    edges = np.diff(np.concatenate([[0], rest.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int(np.count_nonzero(stops - starts >= min_rows))


def _nonnegative_lstsq(x: FloatArray, y: FloatArray) -> FloatArray:
    """Least squares with every coefficient ≥ 0: drop the negative ones and solve again."""
    keep = np.ones(x.shape[1], dtype=bool)
    coef = np.zeros(x.shape[1])
    for _ in range(x.shape[1]):
        coef[:] = 0.0
        if not keep.any():
            break
        coef[keep] = np.linalg.lstsq(x[:, keep], y, rcond=None)[0]
        if np.all(coef >= 0):
            break
        keep &= coef > 0
    return np.maximum(coef, 0.0)


def _blur_fit(x: FloatArray, excess: FloatArray) -> FloatArray:
    """Blur coefficients b (oldest lag first, like the columns of x) with the variance
    ratio 1 + x·b fitted to 1 + ``excess``. Two constraints keep the few samples of a
    move's first tick (hundreds of times the rest noise) from deciding it alone: b does
    not grow with the lag (b_j = Σ_{m≥j} a_m, a ≥ 0: a change matters less as it ages,
    and a lag is not left out because its neighbours carry it), and the fit is in
    relative terms (iteratively reweighted, each row by 1 / (1 + x·b))."""
    tails = np.cumsum(x[:, ::-1], axis=1)  # column m: the m + 1 newest lags summed
    a = np.zeros(x.shape[1])
    for _ in range(_REWEIGHTS):
        w = 1.0 / (1.0 + tails @ a)
        a = _nonnegative_lstsq(tails * w[:, None], excess * w)
    return np.asarray(np.cumsum(a[::-1]), dtype=np.float64)


def _widen(q: FloatArray, b: FloatArray, dof: int) -> float:
    """The factor f ≥ 1 on the blur with quantile(q / (1 + f·b)) ≤ the χ²_dof quantile:
    q the moving samples' rest-normalised squares, b their blur variance ratios."""
    limit = stats.chi2_upper_quantile(dof, _TAIL)
    if q.size == 0 or np.quantile(q, 1 - _TAIL) <= limit:
        return 1.0
    lo, hi = 0.0, 20.0  # log2 of the factor
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if np.quantile(q / (1.0 + 2.0**mid * b), 1 - _TAIL) > limit:
            lo = mid
        else:
            hi = mid
    return float(2.0**hi)


def _gauge_noise(residual: FloatArray, sizes_um: FloatArray) -> tuple[FloatArray, FloatArray]:
    """σ at rest (3,) and the widened blur (3, n) of the gauge residuals (N, 3), from the
    sizes of the target changes on the taps (N, 3, n: ``ServoPrediction.sizes_um``)."""
    rest = sizes_um.max(axis=2) < REST_TARGET_UM  # (N, 3)
    sigma = np.array([np.sqrt(np.mean(np.square(residual[rest[:, i], i]))) for i in range(3)])
    blur = np.zeros((3, sizes_um.shape[2]))
    for i in range(3):
        moving = ~rest[:, i]
        x = sizes_um[moving, i, :]
        q = np.square(residual[moving, i]) / sigma[i] ** 2
        coef = _blur_fit(x, q - 1.0) if moving.any() else blur[i]  # per µm, of σ²
        blur[i] = coef * sigma[i] ** 2 * _widen(q, x @ coef, 1)
    return sigma, blur


def _probe_noise(
    residual: FloatArray, moved: FloatArray, rest: NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """The rest covariance (3, 3) and the widened blur (PROBE_LAGS,) of the probe residuals.

    One factor scales the whole covariance, but a move's error is not spread alike: most
    of it is in the difference of probes 2 and 3 (the rotation), where the rest noise is
    least. So the blur is fitted to each probe's matched filter (the statistic of an
    offset in it) and the largest coefficients kept."""
    r = residual[rest]
    cov = r.T @ r / r.shape[0]
    inv = np.linalg.inv(cov)
    z2 = np.square(residual[~rest] @ (inv / np.sqrt(np.diag(inv))[None, :]))  # ~χ²₁ at rest
    x = moved[~rest]
    coef = np.max([_blur_fit(x, z2[:, j] - 1.0) for j in range(3)], axis=0)
    widen = max(_widen(z2[:, j], x @ coef, 1) for j in range(3))
    return cov, coef * widen


def _rest(gauges_um: FloatArray, skip: int) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The gauges' changes behind each row after the first ``skip`` (``gauge_changes``)
    and which rows are at rest; ValueError when too few are."""
    history = np.repeat(gauges_um[:1], PROBE_LAGS, 0)
    moved = gauge_changes(history, gauges_um)[skip:]  # (N, PROBE_LAGS)
    rest = moved.max(axis=1) < REST_GAUGE_UM
    if np.count_nonzero(rest) < MIN_REST_ROWS:
        raise ValueError(
            f"calibration needs {MIN_REST_ROWS} rows at rest, the window has "
            f"{np.count_nonzero(rest)}"
        )
    return moved, rest


def _after(res: Residuals, skip: int) -> Residuals:
    """``res`` without its first ``skip`` rows."""
    return Residuals(*(getattr(res, f.name)[skip:] for f in fields(Residuals)))


def fit_map(gauges_um: FloatArray, residual_um: FloatArray, order: int) -> ResidualMap:
    """The ``ResidualMap`` of ``order`` fitted to probe residuals (N, 3) at the gauges
    (N, 3), by ridge least squares (the ridge keeps a term the window did not excite at 0)."""
    zero = ResidualMap.zero(order)
    f = zero.features(gauges_um)
    gram = f.T @ f
    ridge = _RIDGE * np.trace(gram) / gram.shape[0] * np.eye(gram.shape[0])
    return ResidualMap(order, np.linalg.solve(gram + ridge, f.T @ residual_um))


def calibrate(
    kinematics: StageKinematics,
    t_s: FloatArray,
    targets_um: FloatArray,
    gauges_um: FloatArray,
    probes_um: FloatArray,
    taps: int = 8,
    map_order: int = 3,
) -> Calibration:
    """Everything the twin learns from a window of normal operation (module docstring).

    The rows are the recorder's, consecutive, at one rate (``t_s`` (N,), the rest (N, 3)
    in µm). Raises ValueError for a window too short, or with too little rest in it.
    """
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    if t.shape[0] < MIN_REST_ROWS or not np.all(np.diff(t) > 0):
        raise ValueError(
            f"calibration needs at least {MIN_REST_ROWS} rows in increasing time, got {t.shape[0]}"
        )
    # the state before the first row is not known: the first rows only fill the history
    skip = max(taps, PROBE_LAGS)
    servo = identify(targets_um, gauges_um, taps, skip=skip, t_s=t)
    plain = TwinModel(kinematics, servo, ResidualMap.zero(map_order))
    whole = plain.step(t, targets_um, gauges_um, probes_um)
    targets = np.asarray(targets_um, dtype=np.float64)
    pred = servo.predict(targets, servo.history(targets[0], t[0] - servo.period_s), t)
    moved, rest = _rest(whole.gauges_um, skip)
    res = _after(whole, skip)
    fitted = fit_map(res.gauges_um[rest], res.probe_um[rest], map_order)
    probe_res = res.probe_um - fitted(res.gauges_um)
    sigma, blur = _gauge_noise(res.gauge_um, pred.sizes_um[skip:])
    cov, probe_blur = _probe_noise(probe_res, moved, rest)
    return Calibration(
        servo=servo,
        residual_map=fitted,
        noise=NoiseModel(sigma, blur, cov, probe_blur),
        rate_hz=float((t.shape[0] - 1) / (t[-1] - t[0])),
        duration_s=float(t[-1] - t[0]),
        rest_points=rest_points(rest, max(1, round(0.02 * (t.shape[0] - 1) / (t[-1] - t[0])))),
    )
