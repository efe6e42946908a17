"""The controller's parameters: defaults and why, validation (closed-loop poles), and
their dictionary form with unit-suffixed keys (what GET/PUT /api/controller carries).

Tolerance and settling window are named after PI GCS's on-target tolerance (parameter
0x07000900) and settling window (0x07000901). Numbers only: no numba, no simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from sim import control_law as law
from sim import paper
from sim.types import FloatArray
from sim.workspace import DEFAULT_STROKE, StrokeRange

Triple = tuple[float, float, float]
_AXES = ("x_um", "y_um", "gamma_urad")
# Per-DOF triples and their dictionary keys (one key per axis, unit in the name).
_TRIPLES = {"tolerance": "tolerance", "sensor_noise": "sensor_noise"}
_SCALARS = (
    "rate_hz",
    "settle_window_s",
    "ki_per_s",
    "estimator_tau_s",
    "model_drift_ratio",
    "motion_blur_ratio",
    "move_time_min_s",
    "velocity_um_per_s",
    "accel_um_per_s2",
    "jerk_um_per_s3",
    "servo_lag_s",
    "mismatch_ratio",
)


# Set by the stage (its stroke, the loop's rate), by a calibration (the Jacobian) or by the
# plant model the stability check judges against (its servo lag and Jacobian mismatch),
# never tuned by hand: ``to_dict`` names them, the console refuses them in a change.
READ_ONLY_FIELDS = frozenset(
    {"jacobian", "stroke_min_um", "stroke_max_um", "rate_hz", "servo_lag_s", "mismatch_ratio"}
)
# What a tuned parameter may be, by physics (units in the names): the probes' noise floor
# (nm) and a tenth of the stroke bound the tolerance; a move must end within seconds, so
# the shaping's velocity, acceleration and jerk have floors; filters and windows are at
# most a second or two. Outside these a value is a typo or an attack, never a tuning.
TUNABLE_BOUNDS: dict[str, tuple[float, float]] = {
    "tolerance_x_um": (0.001, 1.0),
    "tolerance_y_um": (0.001, 1.0),
    "tolerance_gamma_urad": (0.01, 50.0),
    "sensor_noise_x_um": (0.0001, 1.0),
    "sensor_noise_y_um": (0.0001, 1.0),
    "sensor_noise_gamma_urad": (0.001, 10.0),
    "settle_window_s": (0.0, 1.0),
    "ki_per_s": (0.1, 5000.0),
    "estimator_tau_s": (0.0001, 2.0),
    "model_drift_ratio": (0.0, 1.0),
    "motion_blur_ratio": (0.0, 5.0),
    "move_time_min_s": (0.0, 1.0),
    "velocity_um_per_s": (1.0, 1e5),
    "accel_um_per_s2": (10.0, 1e9),
    "jerk_um_per_s3": (1e3, 1e13),
}


class UnstableConfigError(ValueError):
    """A parameter set whose discrete closed-loop poles are not all inside the unit circle."""


def _default_jacobian() -> FloatArray:
    return paper.JACOBIAN_EXPERIMENTAL.copy()


@dataclass(frozen=True)
class ControllerConfig:
    """Gains, shaping, estimator, on-target settings; per-DOF triples are (x µm, y µm, γ µrad).

    Construction validates everything, including that the outer loop is stable
    (``closed_loop_radius`` < 1): an unstable set cannot exist.
    """

    jacobian: FloatArray = field(default_factory=_default_jacobian)
    stroke: StrokeRange = DEFAULT_STROKE
    rate_hz: float = 1000.0
    # On target (GCS 0x07000900): ~3σ of one probe reading; the filtered estimate is far
    # quieter, so this is what the probes can vouch for, not a noise margin.
    tolerance: Triple = (0.08, 0.04, 0.45)
    settle_window_s: float = 0.002  # GCS 0x07000901: inside the tolerance this long
    # Correction rate: c eases to −ê with time constant 1/ki (a third of a tick per tick).
    ki_per_s: float = 300.0
    sensor_noise: Triple = (0.025, 0.012, 0.14)  # rms of one probe reading (eddyNCDT)
    # At rest the estimate averages the probes over ~25 ms (true error ~ σ √(T/2τ)).
    estimator_tau_s: float = 0.025
    # The model error changes by about this fraction of any motion (the gauge curve and
    # the rotation coupling are a few % of stroke): it sets how fast the estimate
    # forgets while the stage moves.
    model_drift_ratio: float = 0.05
    # Gauge and probes disagree, while moving, by about this fraction of the motion in
    # one update (the tip leads the lever, and the gauge is sampled a servo period early):
    # readings taken in motion count for that much less.
    motion_blur_ratio: float = 0.5
    # Shaping, on the actuator that moves furthest: a quintic rest-to-rest move within
    # these limits; ~2.5 ms for 10 µm, the inner servo's own settling time.
    move_time_min_s: float = 0.001
    velocity_um_per_s: float = 8000.0
    accel_um_per_s2: float = 1.2e7
    jerk_um_per_s3: float = 5e10
    # Validation model: the inner servo as a first-order lag, and how far the stage's
    # true Jacobian may differ from ours (a fraction) while the loop must stay stable.
    servo_lag_s: float = 0.001
    mismatch_ratio: float = 0.5

    def __post_init__(self) -> None:
        j = np.array(self.jacobian, dtype=np.float64)
        if j.shape != (3, 3) or not np.all(np.isfinite(j)):
            raise ValueError("jacobian must be a finite 3x3 matrix")
        if abs(np.linalg.det(j)) < 1e-12:
            raise ValueError("jacobian must be invertible")
        j.setflags(write=False)
        object.__setattr__(self, "jacobian", j)
        for name in _SCALARS:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in (
            "rate_hz",
            "ki_per_s",
            "velocity_um_per_s",
            "accel_um_per_s2",
            "jerk_um_per_s3",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"require {name} > 0")
        if self.estimator_tau_s < 1.0 / self.rate_hz:
            raise ValueError("estimator_tau_s must be at least one outer period")
        if not self.mismatch_ratio < 1.0:
            raise ValueError("mismatch_ratio must be < 1")
        for name in _TRIPLES:
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 3 or not all(math.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"{name} must be three finite values > 0")
            object.__setattr__(self, name, values)
        named = self.to_dict()
        for key, (lo, hi) in TUNABLE_BOUNDS.items():
            value = named[key]
            if not lo <= value <= hi:
                raise ValueError(f"{key} must be within [{lo:g}, {hi:g}], got {value:g}")
        radius = self.closed_loop_radius()
        if not radius < 1.0:
            raise UnstableConfigError(
                f"unstable outer loop: a closed-loop pole at |z| = {radius:.3f} "
                f"(ki_per_s {self.ki_per_s:g} at {self.rate_hz:g} Hz, servo lag "
                f"{self.servo_lag_s:g} s, Jacobian mismatch ±{self.mismatch_ratio:g})"
            )

    # --- what the control law needs ---
    def law_vector(self) -> tuple[float, ...]:
        """The configuration vector of ``sim.control_law`` (layout ``C_*``)."""
        dt = 1.0 / self.rate_hz
        k_floor = min(1.0, dt / self.estimator_tau_s)
        r = [s * s for s in self.sensor_noise]
        # Steady Kalman gain K at a random walk Q: Q = R K² / (1 − K).
        q = [ri * k_floor * k_floor / max(1.0 - k_floor, 1e-9) for ri in r]
        vec = [
            *(float(v) for v in self.jacobian.reshape(-1)),
            *(float(v) for v in np.linalg.inv(self.jacobian).reshape(-1)),
            self.stroke.min_um,
            self.stroke.max_um,
            *self.tolerance,
            self.settle_window_s,
            *r,
            *q,
            self.model_drift_ratio**2,
            self.ki_per_s,
            self.motion_blur_ratio**2,
        ]
        assert len(vec) == law.N_CONFIG
        return tuple(vec)

    def move_duration_s(self, distance_um: float) -> float:
        """Duration of a shaped move whose furthest actuator travels distance_um."""
        return law.move_duration_s(
            distance_um,
            self.move_time_min_s,
            self.velocity_um_per_s,
            self.accel_um_per_s2,
            self.jerk_um_per_s3,
        )

    def closed_loop_radius(self) -> float:
        """Largest |pole| of the outer loop over the validation model (per DOF: inner servo
        lag, estimator at its extreme gains, true Jacobian off by ±mismatch_ratio), at the
        outer period and at twice it (a tick late by one deadline)."""
        worst = 0.0
        for dt in (1.0 / self.rate_hz, 2.0 / self.rate_hz):
            alpha = self.ki_per_s * dt
            ps = math.exp(-dt / self.servo_lag_s) if self.servo_lag_s > 0 else 0.0
            for k in (min(1.0, dt / self.estimator_tau_s), 0.5, 1.0):
                for d in np.linspace(-self.mismatch_ratio, self.mismatch_ratio, 11):
                    worst = max(worst, _radius(alpha, k, float(d), ps))
        return worst

    # --- dictionary form ---
    def to_dict(self) -> dict[str, Any]:
        """Unit-suffixed keys (``tolerance_x_um``, ``settle_window_s``…); JSON-ready."""
        out: dict[str, Any] = {
            "jacobian": [[float(v) for v in row] for row in self.jacobian],
            "stroke_min_um": self.stroke.min_um,
            "stroke_max_um": self.stroke.max_um,
        }
        for name, key in _TRIPLES.items():
            for axis, v in zip(_AXES, getattr(self, name), strict=True):
                out[f"{key}_{axis}"] = v
        for name in _SCALARS:
            out[name] = float(getattr(self, name))
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any], base: ControllerConfig | None = None) -> ControllerConfig:
        """Inverse of ``to_dict``; missing keys keep ``base``'s values (default: defaults),
        an unknown key is an error (a typo must not be silently ignored)."""
        b = base if base is not None else cls()
        known = set(b.to_dict())
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown controller parameter(s): {', '.join(unknown)}")
        merged = {**b.to_dict(), **d}
        kwargs: dict[str, Any] = {name: merged[name] for name in _SCALARS}
        for name, key in _TRIPLES.items():
            kwargs[name] = tuple(merged[f"{key}_{axis}"] for axis in _AXES)
        kwargs["jacobian"] = np.array(merged["jacobian"], dtype=np.float64)
        kwargs["stroke"] = StrokeRange(
            float(merged["stroke_min_um"]), float(merged["stroke_max_um"])
        )
        assert set(kwargs) == {f.name for f in fields(cls)}
        return cls(**kwargs)


def _radius(alpha: float, k: float, delta: float, ps: float) -> float:
    """Spectral radius of one DOF's outer loop, state (l, ê, c) at the outer rate.

    The probes see (1 + δ) l where the model says l: ê⁺ = (1 − K) ê + K δ l; the
    correction c⁺ = (1 − α) c − α ê⁺; the servo l⁺ = p l + (1 − p) c⁺ (r = 0).
    """
    e_row = np.array([k * delta, 1.0 - k, 0.0])
    c_row = np.array([0.0, 0.0, 1.0 - alpha]) - alpha * e_row
    l_row = np.array([ps, 0.0, 0.0]) + (1.0 - ps) * c_row
    a = np.vstack([l_row, e_row, c_row])
    return float(np.max(np.abs(np.linalg.eigvals(a))))
