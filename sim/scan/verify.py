"""Verification of a scan before it runs: every limit at every sample, the worst element.

The path is evaluated exactly on a grid m times finer than the rate it will be streamed
at (every streamed sample is on it; m makes the shortest segment at least 32 samples, so
no peak falls between samples), and checked:

- **workspace**: the applied model's exact inverse l = F⁻¹(pose) at every sample, each
  PZT inside the stroke (``sim.models``: eq. 5, or a calibration's quadratic map);
- **voltage**: V ≈ static slope · l inside the amplifier's range;
- **PZT velocity, acceleration, amplifier current**: l̇ = J(l)⁻¹ ṗ and
  l̈ = J(l)⁻¹ (p̈ − H(l̇, l̇)) (J, H the model's first and second derivatives; H = 0 for
  eq. 5), I = C · slope · |l̇| (``ScanLimits``);
- **follow**: per axis, the part of the path above the band the servo follows
  (``ServoModel``: with or without the feed-forward, capped at the stream's Nyquist
  frequency) may nowhere exceed ``follow_tolerance``. It is the path high-passed at the
  band: the FFT of its even extension (C2, as the path starts and ends at rest, so the
  spectrum has no leakage from the ends), bins at and below the band zeroed.

A limit broken is a ``Violation`` naming the limit, the PZT or axis, and where (segment,
line, t). Rate limits pass if the path runs slower: a time scale s divides velocities
by s, accelerations by s² and moves the spectrum down by s (``sim.scan.path.slowed``);
each violation carries the s that fixes it, and the verification the s that fixes all
(None when the workspace or the voltage is broken, which no time scale fixes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim import paper
from sim.models import LinearModel, QuadraticModel
from sim.scan.limits import ScanLimits, ServoModel
from sim.scan.path import Path, build_path
from sim.scan.spec import ScanSpec
from sim.scan.verdict import LimitName, Peak, Verification, Violation, Where
from sim.types import FloatArray
from sim.workspace import DEFAULT_STROKE, StrokeRange

_MIN_SAMPLES_PER_SEGMENT = 32
_MAX_CHECK_SAMPLES = 4_000_000
_STROKE_TOL_UM = 1e-9
_AXES = ("x", "y", "gamma")
_AXIS_UNIT = ("µm", "µm", "µrad")
_PZTS = ("PZT1", "PZT2", "PZT3")


Model = LinearModel | QuadraticModel


@dataclass(frozen=True)
class _Dense:
    """The path on the check grid, and the PZTs' extension and its derivatives."""

    t_s: FloatArray
    pos: FloatArray
    vel: FloatArray
    acc: FloatArray
    seg: NDArray[np.intp]
    l_um: FloatArray
    ldot: FloatArray
    lddot: FloatArray


def _check_rate(path: Path, rate_hz: float) -> float:
    shortest = min(s.t_stop_s - s.t_start_s for s in path.segments)
    m = max(1, math.ceil(_MIN_SAMPLES_PER_SEGMENT / (shortest * rate_hz)))
    while m > 1 and path.duration_s * rate_hz * m > _MAX_CHECK_SAMPLES:
        m -= 1
    return rate_hz * m


def _actuators(
    model: Model, pos: FloatArray, vel: FloatArray, acc: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """l = F⁻¹(p), l̇ = J⁻¹ ṗ, l̈ = J⁻¹ (p̈ − H(l̇, l̇)) for the model's F."""
    if isinstance(model, LinearModel):  # constant J: no per-sample Jacobians to build
        inv = model.inverse_jacobian.T
        return pos @ inv, vel @ inv, acc @ inv
    try:
        l_um = model.inverse(pos)
    except ValueError:  # far outside a quadratic model's box: the linear inverse, as check
        l_um = np.asarray(np.linalg.solve(model.jacobian_at(np.zeros(3)), pos.T).T)
    jac = model.jacobian_at(l_um)
    ldot = np.asarray(np.linalg.solve(jac, vel[..., None])[..., 0], dtype=np.float64)
    rhs = acc
    if isinstance(model, QuadraticModel):
        rhs = acc - np.einsum("kij,ni,nj->nk", model.hessian, ldot, ldot)
    lddot = np.asarray(np.linalg.solve(jac, rhs[..., None])[..., 0], dtype=np.float64)
    return np.asarray(l_um, dtype=np.float64), ldot, lddot


def _dense(path: Path, check_rate_hz: float, model: Model) -> _Dense:
    n = math.ceil(path.duration_s * check_rate_hz - 1e-9) + 1
    t = np.arange(n) / check_rate_hz
    pos, vel, acc = path.evaluate(t)
    starts = np.array([s.t_start_s for s in path.segments])
    seg = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    return _Dense(t, pos, vel, acc, seg.astype(np.intp), *_actuators(model, pos, vel, acc))


def _where(path: Path, d: _Dense, k: int) -> Where:
    i = int(d.seg[k])
    s = path.segments[i]
    return Where(float(d.t_s[k]), i, s.kind, s.line, s.direction)


def _high_pass(x: FloatArray, rate_hz: float, f_hz: float) -> FloatArray:
    """x with its content at and below f_hz removed: the FFT of its even extension."""
    z = np.concatenate([x, x[::-1]])
    spec = np.fft.rfft(z - z.mean())
    spec[np.fft.rfftfreq(z.shape[0], 1.0 / rate_hz) <= f_hz] = 0.0
    return np.asarray(np.fft.irfft(spec, z.shape[0])[: x.shape[0]], dtype=np.float64)


def _follow_peak(x: FloatArray, rate_hz: float, f_hz: float) -> tuple[float, int]:
    hp = np.abs(_high_pass(x, rate_hz, f_hz))
    k = int(np.argmax(hp))
    return float(hp[k]), k


def _follow_scale(x: FloatArray, rate_hz: float, band_hz: float, tol: float) -> float:
    """The smallest s ≥ 1 (to 0.5 %) with the path's content above s · band within tol."""
    hi = 1.0
    while _follow_peak(x, rate_hz, band_hz * hi)[0] > tol:
        hi *= 2.0
        if band_hz * hi > 0.5 * rate_hz:
            return hi  # nothing left above the grid's Nyquist: this slow surely passes
    lo = hi / 2.0
    while hi > 1.0 and hi / lo > 1.005:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if _follow_peak(x, rate_hz, band_hz * mid)[0] <= tol else (mid, hi)
    return hi


def _scale_text(s: float | None) -> str:
    if s is None:
        return "no time scale fixes it"
    return f"the path fits {s:.3g} times slower"


def _workspace_checks(
    path: Path, d: _Dense, stroke: StrokeRange
) -> tuple[list[Peak], list[Violation]]:
    """Each PZT's extension against its stroke at every sample: no time scale fixes it."""
    peaks, bad = [], []
    span = stroke.max_um - stroke.min_um
    for i, name in enumerate(_PZTS):
        l_um = d.l_um[:, i]
        for limit, k, bound in (
            ("max", int(np.argmax(l_um)), stroke.max_um),
            ("min", int(np.argmin(l_um)), stroke.min_um),
        ):
            value, w = float(l_um[k]), _where(path, d, k)
            used = (value - stroke.min_um if limit == "max" else stroke.max_um - value) / span
            peaks.append(Peak(f"extension_{limit}", name, value, "µm", bound, w, used))
            excess = value - bound if limit == "max" else bound - value
            if excess > _STROKE_TOL_UM:
                word = "above its max" if limit == "max" else "below its min"
                text = (
                    f"{name} would need {value:.3f} µm, {word} of {bound:g} µm (stroke "
                    f"{stroke.min_um:g}…{stroke.max_um:g} µm), in the {w.describe()}: "
                    f"outside the workspace, {_scale_text(None)}"
                )
                bad.append(Violation("workspace", name, value, bound, "µm", w, None, text))
    return peaks, bad


def _voltage_checks(path: Path, d: _Dense, lim: ScanLimits) -> list[Violation]:
    """The voltage each PZT needs, V ≈ static slope · l, against the amplifier's range."""
    bad = []
    for i, name in enumerate(_PZTS):
        volts = lim.static_v_per_um * d.l_um[:, i]
        for k, bound, word in (
            (int(np.argmax(volts)), lim.voltage_max_v, "above"),
            (int(np.argmin(volts)), lim.voltage_min_v, "below"),
        ):
            v = float(volts[k])
            if (v > bound) if word == "above" else (v < bound):
                w = _where(path, d, k)
                text = (
                    f"{name} would need about {v:.1f} V, {word} the amplifier's {bound:g} V, "
                    f"in the {w.describe()}: {_scale_text(None)}"
                )
                bad.append(Violation("voltage", name, v, bound, "V", w, None, text))
    return bad


_RATE_WORDS: dict[LimitName, str] = {
    "pzt_velocity": "slew",
    "pzt_acceleration": "acceleration",
    "amplifier_current": "amplifier current",
}


def _rate_checks(path: Path, d: _Dense, lim: ScanLimits) -> tuple[list[Peak], list[Violation]]:
    """PZT velocity, acceleration and current: fixed by slowing (1/s, 1/s², 1/s)."""
    peaks, bad = [], []
    for i, name in enumerate(_PZTS):
        v, a = np.abs(d.ldot[:, i]), np.abs(d.lddot[:, i])
        kv, ka = int(np.argmax(v)), int(np.argmax(a))
        checks: tuple[tuple[LimitName, str, float, float, str, int, int], ...] = (
            ("pzt_velocity", "velocity", float(v[kv]), lim.pzt_velocity_um_s, "µm/s", kv, 1),
            ("pzt_acceleration", "acceleration", float(a[ka]), lim.pzt_accel_um_s2, "µm/s²", ka, 2),
            ("amplifier_current", "current", lim.current_a(float(v[kv])),
             lim.amplifier_current_a, "A", kv, 1),
        )  # fmt: skip
        for limit, quantity, value, bound, unit, k, power in checks:
            w = _where(path, d, k)
            peaks.append(Peak(quantity, name, value, unit, bound, w, value / bound))
            if value > bound:
                s = (value / bound) ** (1.0 / power)
                text = (
                    f"{name} {_RATE_WORDS[limit]} {value:.4g} {unit} exceeds the limit "
                    f"{bound:.4g} {unit} in the {w.describe()}: {_scale_text(s)}"
                )
                bad.append(Violation(limit, name, value, bound, unit, w, s, text))
    return peaks, bad


def _axis_peaks(path: Path, d: _Dense) -> list[Peak]:
    peaks = []
    for i, name in enumerate(_AXES):
        for quantity, arr, unit in (("velocity", d.vel, "/s"), ("acceleration", d.acc, "/s²")):
            k = int(np.argmax(np.abs(arr[:, i])))
            peaks.append(
                Peak(
                    quantity,
                    name,
                    float(abs(arr[k, i])),
                    _AXIS_UNIT[i] + unit,
                    None,
                    _where(path, d, k),
                )
            )
    return peaks


def _follow_checks(
    path: Path,
    d: _Dense,
    check_hz: float,
    band: tuple[float, float, float],
    tol: tuple[float, float, float],
) -> tuple[list[Peak], list[Violation]]:
    """Per axis, the path's content above the band the servo follows."""
    peaks, bad = [], []
    for i, name in enumerate(_AXES):
        value, k = _follow_peak(d.pos[:, i], check_hz, band[i])
        w = _where(path, d, k)
        unit = _AXIS_UNIT[i]
        peaks.append(Peak("follow", name, value, unit, tol[i], w, value / tol[i]))
        if value > tol[i]:
            s = _follow_scale(d.pos[:, i], check_hz, band[i], tol[i])
            text = (
                f"the stage cannot follow {name}: {value:.3g} {unit} of the path lies above "
                f"the {band[i]:.0f} Hz its servo follows (limit {tol[i]:g} {unit}), at the "
                f"{w.describe()}: {_scale_text(s)}"
            )
            bad.append(Violation("follow", name, value, tol[i], unit, w, s, text))
    return peaks, bad


def verify(
    spec: ScanSpec,
    rate_hz: float,
    *,
    feedforward: bool = True,
    model: Model | None = None,
    stroke: StrokeRange = DEFAULT_STROKE,
    limits: ScanLimits | None = None,
    servo: ServoModel | None = None,
) -> Verification:
    """Check ``spec`` streamed at rate_hz (module docstring); ``model`` is the applied
    kinematic model (default eq. 5), ``feedforward`` whether the servo's lag is inverted."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    lim = limits if limits is not None else ScanLimits()
    sm = servo if servo is not None else ServoModel()
    mdl: Model = model if model is not None else LinearModel(paper.JACOBIAN_EXPERIMENTAL)
    path = build_path(spec)
    check_hz = _check_rate(path, rate_hz)
    d = _dense(path, check_hz, mdl)
    p1, v1 = _workspace_checks(path, d, stroke)
    p2, v2 = _rate_checks(path, d, lim)
    band = sm.band_hz(feedforward, rate_hz)
    p3, v3 = _follow_checks(path, d, check_hz, band, lim.follow_tolerance)
    peaks = (*_axis_peaks(path, d), *p1, *p2, *p3)
    bad = (*v1, *_voltage_checks(path, d, lim), *v2, *v3)
    scales = [v.time_scale for v in bad]
    scale: float | None = 1.0
    if any(s is None for s in scales):
        scale = None
    elif scales:
        scale = _round_up(max(s for s in scales if s is not None))
    worst = max((p for p in peaks if p.ratio is not None), key=lambda p: p.ratio or 0.0)
    return Verification(not bad, bad, scale, peaks, worst, feedforward, float(rate_hz),
                        check_hz, path.duration_s, lim, sm, stroke)  # fmt: skip


def _round_up(s: float) -> float:
    """s rounded up to three significant digits and 0.5 % more: a margin the slowed path's
    own grid and FFT cannot eat."""
    s *= 1.005
    e = math.floor(math.log10(s)) - 2
    return float(f"{math.ceil(s / 10.0**e)}e{e}")  # the decimal, not q · 10^e's rounding
