"""Normal operation and injected faults on the simulated stage, recorded as the console's rows.

The twin's tests and its benchmark need long stretches of what the stage process records
each tick (actuator targets, strain gauges, raw probe gaps) from random moves in either
loop mode, with a fault appearing at a known time. ``run_scenario`` steps
``sim.controller.Controller`` and ``sim.plant.SimulatedStage`` together on a virtual
clock through the same compiled per-tick path the console's loop uses (the plant's
exchange with its probe set, the probes' pose, the control law on one vector), so ten
minutes of operation take a few seconds. Faults act where a real one would, on what
the device does or reports, and the controller sees them too (a drifting probe pulls
the closed loop along):

- ``ProbeDrift``: a probe's reading gains an offset growing at ``um_per_s``;
- ``ProbeGain``: a probe reads g0 + factor·(gap − g0) (``sim.probes.ProbeErrors`` scale);
- ``StrokeLoss``: an actuator delivers ``factor`` of its target, reached over ``ramp_s``.
  With ``seen_by_gauge`` the gauge reads the short extension (the servo's target is not
  reached); without it the gauge still reads the target (its sensitivity rose by
  1/factor) and only the platform falls short;
- ``ServoDrop``: an axis's servo switches off (voltage mode holding its last voltage);
- ``Stiffness``: the mechanism's eq. 4 stiffness is scaled by ``factor``: the run goes
  on with a stage built so (the same skew S, so the gauge-to-pose gain changes), settled
  beforehand at the targets of the moment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from sim import control_law as law
from sim.controller import Controller, ControllerConfig, LoopMode
from sim.plant import PlantParams, SimulatedStage, kernel
from sim.plant.mechanics import build_mechanism
from sim.probes import ProbeErrors, ProbeGeometry
from sim.types import FloatArray, Pose

_RATE_HZ = 1000.0
_Z_BATCH = 4096  # probe normal deviates drawn at a time (as the simulated backend does)


@dataclass(frozen=True)
class ProbeDrift:
    """Probe ``channel`` (1-3) drifts by ``um_per_s`` from ``start_s``."""

    channel: int
    um_per_s: float
    start_s: float


@dataclass(frozen=True)
class ProbeGain:
    """Probe ``channel`` (1-3) reads ``factor`` of its displacement from ``start_s``."""

    channel: int
    factor: float
    start_s: float


@dataclass(frozen=True)
class StrokeLoss:
    """Actuator ``axis`` (1-3) delivers ``factor`` of its target, reached over ``ramp_s``
    from ``start_s`` (a stack depolarising, not a jump of the gauge's reading)."""

    axis: int
    factor: float
    start_s: float
    seen_by_gauge: bool = True
    ramp_s: float = 0.2


@dataclass(frozen=True)
class ServoDrop:
    """Actuator ``axis`` (1-3)'s servo switches off at ``start_s``."""

    axis: int
    start_s: float


@dataclass(frozen=True)
class Stiffness:
    """The mechanism's stiffness (eq. 4) becomes ``factor`` of nominal at ``start_s``."""

    factor: float
    start_s: float


Fault = ProbeDrift | ProbeGain | StrokeLoss | ServoDrop | Stiffness


@dataclass(frozen=True)
class Recording:
    """One row per tick, as the console's recorder keeps them (µm, s)."""

    t_s: FloatArray  # (N,)
    targets_um: FloatArray  # (N, 3) actuator targets sent this tick
    gauges_um: FloatArray  # (N, 3) strain gauges read after it
    probes_um: FloatArray  # (N, 3) raw probe gaps read after it
    true_pose: FloatArray  # (N, 3) the simulator's truth (x µm, y µm, γ µrad)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def slice(self, start: int, stop: int) -> Recording:
        """Rows start..stop-1."""
        return Recording(*(a[start:stop] for a in (self.t_s, self.targets_um, self.gauges_um,
                                                  self.probes_um, self.true_pose)))  # fmt: skip


@dataclass(frozen=True)
class Scenario:
    """Random moves: a new reachable setpoint every ``hold_s`` (uniform in the range).

    Setpoints are drawn as ``sim.experiments.random_points`` draws them: uniform in the
    actuator box shrunk by ``margin_um``, mapped through the controller's Jacobian.
    """

    duration_s: float
    seed: int = 1
    mode: LoopMode = "open"
    hold_s: tuple[float, float] = (0.05, 0.5)
    margin_um: float = 0.5
    faults: Sequence[Fault] = ()
    params: PlantParams = field(default_factory=PlantParams)
    probe_errors: ProbeErrors = field(default_factory=ProbeErrors)
    geometry: ProbeGeometry = field(default_factory=ProbeGeometry)


def stiffer_params(params: PlantParams, factor: float) -> PlantParams:
    """``params`` with the eq. 4 stiffness scaled by ``factor`` and the same skew S.

    ``build_mechanism`` chooses S so that the gauge-to-pose map is the params' Jacobian;
    scaling that Jacobian by the change of the static transmission T = k_b (K + k_b)⁻¹
    keeps S, so the new stiffness shows as the gain change it causes."""
    if not factor > 0:
        raise ValueError(f"require a stiffness factor > 0, got {factor}")
    stiff = replace(params, stiffness_n_per_m=params.stiffness_n_per_m * factor)
    t_old = build_mechanism(params).transmission
    t_new = build_mechanism(stiff).transmission
    jac = params.jacobian @ np.linalg.inv(t_old) @ t_new  # S = J_geo⁻¹ J T⁻¹ unchanged
    return replace(stiff, jacobian=jac)


def _setpoints(sc: Scenario, ctrl: Controller) -> dict[int, Pose]:
    """The setpoint of each tick that gets a new one: a hold time, then extensions
    uniform in the shrunk box mapped through eq. 5, drawn move by move (so a longer run
    begins with the moves of a shorter one)."""
    rng = np.random.default_rng(sc.seed)
    n_ticks = round(sc.duration_s * _RATE_HZ)
    lo, hi = sc.hold_s
    s = ctrl.config.stroke
    moves: dict[int, Pose] = {}
    k = 0
    while k < n_ticks:
        ext = rng.uniform(s.min_um + sc.margin_um, s.max_um - sc.margin_um, size=3)
        pose = ctrl.kinematics.forward(ext)
        moves[k] = Pose(float(pose[0]), float(pose[1]), float(pose[2]))
        k += max(1, round(rng.uniform(lo, hi) * _RATE_HZ))
    return moves


class _Runner:
    """The per-tick exchange of ``run_scenario``: the console's loop, without the server."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.stage = SimulatedStage(sc.params, seed=sc.seed)
        self.ctrl = Controller(ControllerConfig())
        self.ctrl.set_mode(sc.mode)
        self.rng = np.random.default_rng(np.random.SeedSequence([sc.seed, 3]))
        self.pz = np.zeros(kernel.PE_N + _Z_BATCH)
        self.pz[: kernel.PG_N] = sc.geometry.packed
        self.pz[kernel.PG_N : kernel.PE_N] = sc.probe_errors.packed
        self.zi = self.pz.shape[0]
        # the tick vector: readings (kernel.R_*, gaps at R_PROBE), probe pose, law output
        self.pose_at = kernel.R_PROBE + 3
        self.out_at = self.pose_at + 3
        self.v = np.zeros(self.out_at + law.N_OUT + 1)
        self.targets = np.zeros(3)
        self.gauge_scale = np.ones(3)
        self.target_scale = np.ones(3)
        self.drift = np.zeros(3)  # µm/s per probe
        self.drift_t0 = np.zeros(3)
        self.gain = np.ones(3)
        self.faulty = False  # any fault acting on the targets or readings
        self.strokes: list[StrokeLoss] = []

    @property
    def width(self) -> int:
        """The part of the tick vector a row keeps: readings, probes' pose, targets."""
        return self.out_at + 3

    def exchange(self, t_s: float) -> None:
        v, pz = self.v, self.pz
        self.ctrl.update_into(v, kernel.R_GAUGE, self.pose_at, True, 1e-3, self.out_at)
        for f in self.strokes:
            self._ramp_stroke(f, t_s)
        if self.faulty:
            np.multiply(v[self.out_at : self.out_at + 3], self.target_scale, out=self.targets)
        else:
            self.targets[:] = v[self.out_at : self.out_at + 3]
        if self.zi + kernel.N_PROBE_Z > pz.shape[0]:
            pz[kernel.PE_N :] = self.rng.standard_normal(_Z_BATCH)
            self.zi = kernel.PE_N
        self.stage.advance_probed(self.targets, 1e-3, v, pz, self.zi)
        self.zi += kernel.N_PROBE_Z
        if self.faulty:
            self._distort(t_s)
        self.sc.geometry.pose_into(v, kernel.R_PROBE, self.pose_at)

    def _distort(self, t_s: float) -> None:
        """What the faults do to the readings."""
        v = self.v
        g = v[kernel.R_PROBE : kernel.R_PROBE + 3]
        g0 = self.sc.geometry.gaps_um
        g[:] = g0 + self.gain * (g - g0) + self.drift * np.maximum(t_s - self.drift_t0, 0.0)
        v[kernel.R_GAUGE : kernel.R_GAUGE + 3] *= self.gauge_scale

    def apply(self, fault: Fault) -> None:
        self.faulty = True
        if isinstance(fault, ProbeDrift):
            self.drift[fault.channel - 1] = fault.um_per_s
            self.drift_t0[fault.channel - 1] = fault.start_s
        elif isinstance(fault, ProbeGain):
            self.gain[fault.channel - 1] = fault.factor
        elif isinstance(fault, StrokeLoss):
            self.strokes.append(fault)
        elif isinstance(fault, ServoDrop):
            flags = [bool(f > 0.5) for f in self.stage.servo]
            flags[fault.axis - 1] = False
            self.stage.set_servo((flags[0], flags[1], flags[2]))
        else:
            self._swap_stage(fault.factor)

    def _ramp_stroke(self, f: StrokeLoss, t_s: float) -> None:
        share = min(max((t_s - f.start_s) / f.ramp_s, 0.0), 1.0) if f.ramp_s > 0 else 1.0
        factor = 1.0 + share * (f.factor - 1.0)
        self.target_scale[f.axis - 1] = factor
        if not f.seen_by_gauge:
            self.gauge_scale[f.axis - 1] = 1.0 / factor

    def _swap_stage(self, factor: float) -> None:
        """Go on with a stage of another stiffness, settled at the present targets."""
        new = SimulatedStage(stiffer_params(self.sc.params, factor), seed=self.sc.seed + 1)
        new.advance(self.targets.tolist(), 0.2)
        new.t_s = self.stage.t_s
        self.stage = new


def _check(sc: Scenario) -> None:
    if not (np.isfinite(sc.duration_s) and sc.duration_s > 0):
        raise ValueError(f"require duration_s > 0, got {sc.duration_s}")
    lo, hi = sc.hold_s
    if not 0 < lo <= hi:
        raise ValueError(f"require 0 < hold_s[0] <= hold_s[1], got {sc.hold_s}")
    for f in sc.faults:
        n = f.channel if isinstance(f, ProbeDrift | ProbeGain) else getattr(f, "axis", 1)
        if n not in (1, 2, 3):
            raise ValueError(f"{f}: channels and axes are 1, 2 or 3")


def run_scenario(sc: Scenario) -> Recording:
    """Run ``sc`` and return its rows (see the module docstring)."""
    _check(sc)
    r = _Runner(sc)
    n = round(sc.duration_s * _RATE_HZ)
    moves = _setpoints(sc, r.ctrl)
    faults = sorted(sc.faults, key=lambda f: f.start_s)
    due = [round(f.start_s * _RATE_HZ) for f in faults]
    t = np.arange(1, n + 1) / _RATE_HZ
    rows = np.empty((n, r.width))
    v, w = r.v, r.width
    fi = 0
    for k in range(n):
        while fi < len(faults) and due[fi] <= k:
            r.apply(faults[fi])
            fi += 1
        pose = moves.get(k)
        if pose is not None:
            r.ctrl.set_setpoint(pose)
        r.exchange(float(t[k]))
        rows[k] = v[:w]

    def cols(at: int) -> FloatArray:
        return np.ascontiguousarray(rows[:, at : at + 3])

    return Recording(t, cols(r.out_at), cols(kernel.R_GAUGE), cols(kernel.R_PROBE),
                     cols(kernel.R_TRUE))  # fmt: skip
