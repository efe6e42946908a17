"""The twin's model: what the stage should read, given the targets the console sent.

Fed each tick's actuator targets and readings (in batches of N ticks, state carried
between batches), it predicts

- the strain gauges from the targets, through the servo's step response
  (``sim.twin.servo``);
- the three raw probe gaps from the *measured* gauges, through the applied kinematics
  (``sim.kinematics.StageKinematics``: eq. 5 or a calibrated model, then the exact
  ray-plane gaps of its probe geometry), plus a smooth correction learned at connect
  (``ResidualMap``: what the applied model leaves of the stage's static map, about
  0.18 µm in each probe with eq. 5 on the simulated stage, 3 nm after it).

Predicting the probes from the measured gauges, not the predicted ones, splits the
faults in two: a servo fault (a gauge that stops following) shows in the gauge residual
only; a fault between gauge and probe (the probe itself, a hinge, stroke lost after the
gauge) in the probe residual only. The pose residual (x µm, y µm, γ µrad) is the probe
residual through the probes' rest Jacobian, exact to ~γ (1e-3) of itself.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from sim.kinematics import StageKinematics
from sim.models import QuadraticModel
from sim.twin.servo import PLANT_1KHZ, ServoHistory, ServoModel
from sim.types import FloatArray

_URAD = 1e-6
_UM_PER_MM = 1e3


def _terms(order: int) -> list[tuple[int, ...]]:
    return [t for n in range(1, order + 1)
            for t in itertools.combinations_with_replacement(range(3), n)]  # fmt: skip


@dataclass(frozen=True)
class ResidualMap:
    """A polynomial in the gauges (µm) added to the predicted gaps (µm): the stage's static
    map less the applied model's, fitted at connect (``sim.twin.calibrate``).

    Features are the monomials up to ``order`` of u = (l − ``center_um``)/``scale_um``,
    the constant first; ``coef`` is (features, 3), one column per probe.
    """

    order: int
    coef: FloatArray
    center_um: float = 5.0
    scale_um: float = 5.0

    def __post_init__(self) -> None:
        if self.order not in (0, 1, 2, 3):
            raise ValueError(f"a residual map has order 0 to 3, got {self.order}")
        n = 1 + len(_terms(self.order))
        coef = np.array(self.coef, dtype=np.float64)
        if coef.shape != (n, 3) or not np.all(np.isfinite(coef)):
            raise ValueError(f"order {self.order} needs finite coefficients of shape ({n}, 3)")
        coef.setflags(write=False)
        object.__setattr__(self, "coef", coef)
        # each monomial of degree d ≥ 2 as the product of one of degree d − 1 and one u
        cols: list[tuple[int, ...]] = [(i,) for i in range(3)]
        degrees: list[tuple[int, int, FloatArray, FloatArray]] = []
        for d in range(2, self.order + 1):
            new = [t for t in _terms(d) if len(t) == d]
            left = np.array([1 + cols.index(t[:-1]) for t in new])
            right = np.array([1 + t[-1] for t in new])
            degrees.append((1 + len(cols), 1 + len(cols) + len(new), left, right))
            cols.extend(new)
        object.__setattr__(self, "_degrees", degrees)

    @classmethod
    def zero(cls, order: int = 3) -> ResidualMap:
        return cls(order, np.zeros((1 + len(_terms(order)), 3)))

    def features(self, gauges_um: FloatArray) -> FloatArray:
        """The monomials (N, features) of the gauges (N, 3)."""
        n = gauges_um.shape[0]
        f = np.empty((n, self.coef.shape[0]))
        f[:, 0] = 1.0
        if self.order >= 1:
            f[:, 1:4] = (gauges_um - self.center_um) * (1.0 / self.scale_um)
        for lo, hi, left, right in self._degrees:  # type: ignore[attr-defined]
            np.multiply(f[:, left], f[:, right], out=f[:, lo:hi])
        return f

    def __call__(self, gauges_um: FloatArray) -> FloatArray:
        return np.asarray(self.features(gauges_um) @ self.coef, dtype=np.float64)


class ProbeMap:
    """The applied kinematics as a batch map: gauges (N, 3) → exact probe gaps (N, 3).

    The pose is the applied model's (``StageKinematics.exact``: A l, plus C (l ⊗ l) for a
    quadratic model); the gaps are ``ProbeGeometry``'s ray-plane intersection rewritten
    for arrays: with the target rotated by γ and shifted by t = (x, y),
    gap = (n·p)/cos γ + n·(t − q) + tan γ · n⊥·(t − q), n⊥ = (−n_y, n_x).
    """

    def __init__(self, kinematics: StageKinematics) -> None:
        model = kinematics.exact
        self._quadratic: FloatArray | None = None
        if isinstance(model, QuadraticModel):
            self._linear, self._quadratic = model.linear.T.copy(), model.quadratic.T.copy()
        else:
            self._linear = np.array(model.jacobian, dtype=np.float64).T.copy()
        geo = kinematics.probes
        n = np.array(geo.normals, dtype=np.float64)
        perp = np.stack([-n[:, 1], n[:, 0]], axis=1)
        p = np.array(geo.points_mm, dtype=np.float64) * _UM_PER_MM
        q = p - np.array(geo.gaps_um)[:, None] * n
        self.normals, self.perp = n, perp
        self.n_dot_p = np.einsum("ij,ij->i", n, p)
        self.stand_off_um = np.array(geo.gaps_um, dtype=np.float64)
        self.perp_q = np.einsum("ij,ij->i", perp, q)
        self._planar = np.concatenate([n, perp], axis=0).T.copy()  # (2, 6)
        self.rest_inverse = np.linalg.inv(geo.linear_map())  # pose change per gap change
        # probe displacement per actuator µm at rest: the pzt_i signatures' directions
        self.probe_per_actuator = geo.linear_map() @ self._linear.T

    def pose(self, gauges_um: FloatArray) -> FloatArray:
        """The applied model's pose (N, 3) at the gauges (N, 3)."""
        pose = gauges_um @ self._linear
        if self._quadratic is not None:
            i, j = np.triu_indices(3)
            pose += (gauges_um[:, i] * gauges_um[:, j]) @ self._quadratic
        return np.asarray(pose, dtype=np.float64)

    def gaps(self, pose: FloatArray) -> FloatArray:
        """Exact gaps (N, 3) of the poses (N, 3): x µm, y µm, γ µrad."""
        g = pose[:, 2] * _URAD
        planar = pose[:, :2] @ self._planar  # n·t, then n⊥·t
        out = planar[:, :3] + (self.stand_off_um - self.n_dot_p)
        out += (1.0 / np.cos(g))[:, None] * self.n_dot_p
        out += np.tan(g)[:, None] * (planar[:, 3:] - self.perp_q)
        return np.asarray(out, dtype=np.float64)


GAUGE_DEADBAND_UM = 0.01  # 4σ of a gauge's change from tick to tick at rest (2.8 nm)
PROBE_LAGS = 16  # ticks after a gauge change the probes may still disagree (10 measured)


@dataclass(frozen=True)
class NoiseModel:
    """How far each reading may be from the prediction, measured at connect.

    At rest a gauge residual has variance ``gauge_sigma_um``² and the probe residual the
    covariance ``probe_cov_um2`` (3, 3: probes 2 and 3 share an oscillator's noise).
    While the stage moves the model is off by more: the gauge's variance grows by
    Σ_j ``gauge_blur``[i, j]·|ΔT_{k−j}| (µm² per µm of target change j ticks ago, (3, n),
    oldest lag first; measured, the servo model's error grows about as the square root
    of the change: 13 nm at 0.02 µm, 150 nm at 2 µm), the probes' covariance is
    multiplied by
    1 + Σ_j ``probe_blur``[j]·m_{k−j}, m the gauges' change j ticks ago (per µm,
    ``gauge_changes``, (PROBE_LAGS,)).
    """

    gauge_sigma_um: FloatArray
    gauge_blur: FloatArray
    probe_cov_um2: FloatArray
    probe_blur: FloatArray

    def __post_init__(self) -> None:
        for name, shape in (("gauge_sigma_um", (3,)), ("probe_cov_um2", (3, 3)),
                            ("probe_blur", (PROBE_LAGS,))):  # fmt: skip
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite with shape {shape}, got {a.shape}")
        blur = np.asarray(self.gauge_blur, dtype=np.float64)
        if blur.ndim != 2 or blur.shape[0] != 3 or not np.all(np.isfinite(blur)):
            raise ValueError(f"gauge_blur must be finite with shape (3, n), got {blur.shape}")
        if np.any(np.asarray(self.gauge_sigma_um) <= 0):
            raise ValueError("gauge_sigma_um must be > 0")
        if np.any(np.linalg.eigvalsh(np.asarray(self.probe_cov_um2)) <= 0):
            raise ValueError("probe_cov_um2 must be positive definite")

    @classmethod
    def nominal(cls, taps: int) -> NoiseModel:
        """The simulated stage's sensor noise (``sim.plant``, ``sim.probes``), no blur:
        a placeholder until the noise is measured."""
        own, common = 0.004**2, 0.0117**2
        cov = np.diag([0.025**2, own + common, own + common])
        cov[1, 2] = cov[2, 1] = common
        return cls(np.full(3, 0.002), np.zeros((3, taps)), cov, np.zeros(PROBE_LAGS))


@dataclass(frozen=True)
class Residuals:
    """N ticks of what the stage read less what the twin predicted, with what the tests need.

    Residuals are measured − predicted: ``gauge_um`` (N, 3), ``probe_um`` (N, 3) and the
    pose's ``pose`` (N, 3: x µm, y µm, γ µrad). ``gauge_var_um2`` (N, 3) is each gauge
    residual's variance, ``probe_scale`` (N,) the factor on the probes' rest covariance
    (``NoiseModel``). ``predicted_gauge_um``, ``displacement_um`` (predicted gap less the
    stand-off) and ``gauges_um`` (measured) are the gain tests' regressors.
    """

    t_s: FloatArray
    gauge_um: FloatArray
    probe_um: FloatArray
    pose: FloatArray
    gauge_var_um2: FloatArray
    probe_scale: FloatArray
    predicted_gauge_um: FloatArray
    displacement_um: FloatArray
    gauges_um: FloatArray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def check_rows(
    t_s: FloatArray, targets_um: FloatArray, gauges_um: FloatArray, probes_um: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The batch as float64 arrays, t_s (N,) and the rest (N, 3), all finite; else
    ValueError naming what is wrong."""
    t = np.ascontiguousarray(t_s, dtype=np.float64).reshape(-1)
    n = t.shape[0]
    named = (("targets_um", targets_um), ("gauges_um", gauges_um), ("probes_um", probes_um))
    rows = [_rows(name, a, n) for name, a in named]
    if not all(np.isfinite(a).all() for a in rows):
        raise ValueError("the twin needs finite targets, gauges and probe gaps")
    return t, rows[0], rows[1], rows[2]


def _rows(name: str, a: FloatArray, n: int | None) -> FloatArray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        want = "(N, 3)" if n is None else f"({n}, 3)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return a


# The blur (``NoiseModel``) is calibrated on rows a period apart. A row read off that grid
# while the stage moves (a short tick after a late one: 0.4-0.8 periods) caught the
# motion at another phase than any calibrated row, the platform's lag behind the gauges
# and the servo's response between taps: its blur is widened by 1 + G (dt/P - 1)^2, twice
# for a tick 10 % off, 37 times for one 0.4 periods after the last. At rest the blur is
# zero and nothing changes.
OFF_GRID_GAIN = 100.0


def off_grid_factor(dt_s: FloatArray, period_s: float) -> FloatArray:
    """The factor on each row's blur for its interval from the row before (s)."""
    return 1.0 + OFF_GRID_GAIN * np.square(np.asarray(dt_s) / period_s - 1.0)


def gauge_changes(history_um: FloatArray, gauges_um: FloatArray) -> FloatArray:
    """Gauge changes (N, PROBE_LAGS, µm) behind each of N ticks, oldest lag first: each
    actuator's |Δg| less ``GAUGE_DEADBAND_UM`` (what its noise moves it), summed over the
    actuators; after the PROBE_LAGS rows of ``history_um``."""
    pad = np.concatenate([history_um, gauges_um])
    d = np.maximum(np.abs(np.diff(pad, axis=0)) - GAUGE_DEADBAND_UM, 0.0).sum(axis=1)
    return np.lib.stride_tricks.sliding_window_view(d, PROBE_LAGS)


class TwinModel:
    """The twin fed batch by batch (see the module docstring); state: the servo's recent
    targets and the recent gauges, started resting at the first batch's first row."""

    def __init__(
        self,
        kinematics: StageKinematics,
        servo: ServoModel = PLANT_1KHZ,
        residual_map: ResidualMap | None = None,
        noise: NoiseModel | None = None,
    ) -> None:
        self.kinematics = kinematics
        self.servo = servo
        self.residual_map = residual_map if residual_map is not None else ResidualMap.zero()
        self.noise = noise if noise is not None else NoiseModel.nominal(servo.taps)
        if self.noise.gauge_blur.shape != (3, servo.taps):
            raise ValueError(f"gauge_blur must have shape (3, {servo.taps}) for this servo")
        self.probe_map = ProbeMap(kinematics)
        self._targets: ServoHistory | None = None
        self._gauges = np.zeros((PROBE_LAGS, 3))

    def reset(self) -> None:
        """Forget the state: the next batch starts resting at its first row."""
        self._targets = None

    def predicted_gaps(self, gauges_um: FloatArray) -> FloatArray:
        """What the probes should read (N, 3) at the measured gauges (N, 3)."""
        return self.probe_map.gaps(self.probe_map.pose(gauges_um)) + self.residual_map(gauges_um)

    def step(
        self, t_s: FloatArray, targets_um: FloatArray, gauges_um: FloatArray, probes_um: FloatArray
    ) -> Residuals:
        """The residuals of N ticks: targets sent, then the gauges and probe gaps read
        (µm, (N, 3) each; t_s (N,)). Rows must be finite (a tick without probes is not
        a tick the twin can judge)."""
        t, targets, gauges, probes = check_rows(t_s, targets_um, gauges_um, probes_um)
        if self._targets is None:
            self._targets = self.servo.history(targets[0], t[0] - self.servo.period_s)
            self._gauges = np.repeat(gauges[:1], PROBE_LAGS, 0)
        dt = np.diff(t, prepend=self._targets.t_s[-1])
        servo = self.servo.predict(targets, self._targets, t)
        self._targets = servo.history
        widen = off_grid_factor(dt, self.servo.period_s)
        moved = gauge_changes(self._gauges, gauges)
        self._gauges = np.concatenate([self._gauges, gauges])[-PROBE_LAGS:]
        nm = self.noise
        gaps = self.predicted_gaps(gauges)
        probe_res = probes - gaps
        return Residuals(
            t_s=t,
            gauge_um=gauges - servo.gauges_um,
            probe_um=probe_res,
            pose=probe_res @ self.probe_map.rest_inverse.T,
            gauge_var_um2=nm.gauge_sigma_um**2
            + widen[:, None] * np.einsum("kij,ij->ki", servo.sizes_um, nm.gauge_blur),
            probe_scale=1.0 + widen * (moved @ nm.probe_blur),
            predicted_gauge_um=servo.gauges_um,
            displacement_um=gaps - self.probe_map.stand_off_um,
            gauges_um=gauges,
        )
