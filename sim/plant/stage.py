"""The simulated stage: three servoed PZT actuators driving the 3RRR mechanism.

``SimulatedStage.advance(targets, dt)`` runs the 10 kHz loop of ``sim.plant.kernel`` for
dt and returns what the hardware would report (strain gauges, amplifier voltages, the
eddy-current pose) together with the simulator's truth. Time is virtual: it passes only
inside ``advance``. Noise comes from two generators spawned from ``seed`` (gauges and
probes), so a run is reproducible and ``reset`` continues the same streams.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim import filters
from sim.plant import kernel
from sim.plant.mechanics import Mechanism, build_mechanism
from sim.plant.params import PlantParams
from sim.types import FloatArray, Pose
from sim.workspace import StrokeRange

Triple = tuple[float, float, float]
_STROKE_TOL_UM = 1e-6


@dataclass(frozen=True)
class PlantReadings:
    """What the stage reports after a step, and the truth the simulator knows."""

    t_s: float  # simulated time
    strain_um: Triple  # strain-gauge extensions (noisy), µm
    voltage_v: Triple  # amplifier outputs, V
    sensor_pose: Pose  # pose from the three eddy-current probes (noisy)
    true_pose: Pose  # the simulator's truth
    true_l_um: Triple  # true PZT (tip) extensions, µm
    servo_on: tuple[bool, bool, bool]


def _triple(values: Sequence[float] | FloatArray, what: str) -> FloatArray:
    a = np.array(values, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{what} needs 3 values, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite")
    return a


def _as_triple(a: FloatArray) -> Triple:
    return (float(a[0]), float(a[1]), float(a[2]))


def _pack_pars(p: PlantParams, mech: Mechanism, thresholds_v: FloatArray) -> FloatArray:
    w = p.hysteresis_weight
    ascent = (1.0 - w) * p.voltage_max_v + w * np.maximum(p.voltage_max_v - thresholds_v, 0).mean()
    values = {
        "kp_v_per_um": p.servo_kp_v_per_um,
        "ki_ts_v_per_um": p.servo_ki_v_per_um_s * p.servo_period_s,
        "voltage_min_v": p.voltage_min_v,
        "voltage_max_v": p.voltage_max_v,
        "slew_v_per_step": p.slew_v_per_s * p.servo_period_s,
        "weight_linear": 1.0 - w,
        "weight_play": w,
        "free_um_per_v": p.free_stroke_um / ascent,
        "tip_from_free": mech.tip_from_free,
        "tip_from_lever": mech.tip_from_lever,
        "nl_1": p.input_nonlinearity[0],
        "nl_2": p.input_nonlinearity[1],
        "nl_3": p.input_nonlinearity[2],
        "stroke_min_um": p.stroke.min_um,
        "stroke_span_um": p.stroke.max_um - p.stroke.min_um,
        **dict(
            zip(
                ("notch_b0", "notch_b1", "notch_b2", "notch_a1", "notch_a2"),
                p.servo_notch,
                strict=True,
            )
        ),
    }
    return np.array([values[name] for name in kernel.PARS], dtype=np.float64)


class SimulatedStage:
    """The stage of the paper, simulated; see the module docstring."""

    def __init__(self, params: PlantParams | None = None, seed: int = 0) -> None:
        self.params = params if params is not None else PlantParams()
        self.mechanism = build_mechanism(self.params)
        self.stroke: StrokeRange = self.params.stroke
        self.servo_rate_hz: float = self.params.servo_rate_hz
        n_ops = self.params.hysteresis_operators
        # Play thresholds spread over half the amplifier span: loops of every size.
        span_v = self.params.voltage_max_v - self.params.voltage_min_v
        self.thresholds_v = 0.5 * span_v * np.arange(1, n_ops + 1) / (n_ops + 1)
        self.pars = _pack_pars(self.params, self.mechanism, self.thresholds_v)
        self._ad = np.ascontiguousarray(self.mechanism.ad)
        self._bd = np.ascontiguousarray(self.mechanism.bd)
        self._lever_to_l = np.linalg.inv(self.mechanism.transmission)
        mech = self.mechanism
        # Arguments of kernel.pose_scalar after q: the output map of mechanics.pose_from_lever.
        self._geo = (
            np.ascontiguousarray(mech.skew),
            np.ascontiguousarray(mech.geometry_jacobian),
            np.ascontiguousarray(mech.geometry_hessian),
            self._lever_to_l,
            float(self.params.rotation_coupling),
            float(self.stroke.max_um - self.stroke.min_um),
        )
        strain_seq, sensor_seq = np.random.SeedSequence(seed).spawn(2)
        self._rng_strain = np.random.Generator(np.random.PCG64(strain_seq))
        self._rng_sensor = np.random.Generator(np.random.PCG64(sensor_seq))
        self._out = np.zeros(6)  # scratch for readings(): true pose, true tip
        self.reset()
        self._warm_up()

    def _warm_up(self) -> None:
        """Call each compiled kernel once on scratch state, so that loading (or compiling)
        them happens here and not in the first tick of a real-time loop."""
        x, volts, integ, play, notch, gauge = (
            a.copy() for a in (self.x, self.volts, self.integ, self.play, self.notch, self.gauge)
        )
        zeros = np.zeros(3)
        kernel.servo_run(
            1, zeros, self.servo, zeros, np.zeros((1, 3)), x, volts, integ, play, notch, gauge,
            self._ad, self._bd, self.thresholds_v, self.pars,
        )  # fmt: skip
        self.true_pose_array()
        self.true_tip_um()
        self.readings()

    # ----- state -----
    def reset(self) -> None:
        """Back to rest (0 V, servo on, demagnetised stacks); the noise streams continue."""
        self.x = np.zeros(6)  # lever inputs q (µm) and their rates (µm/s)
        self.volts = np.zeros(3)
        self.integ = np.zeros(3)
        self.play = np.zeros((3, self.params.hysteresis_operators))
        self.notch = np.zeros((3, 2))  # the servo notch's filter state per actuator
        self.gauge = np.zeros(3)
        self.servo = np.ones(3)
        self.voltage_set = np.zeros(3)
        self.targets = np.zeros(3)
        self.t_s = 0.0
        self._steps = 0
        self._sensor_noise = self._draw_sensor_noise()

    def _draw_sensor_noise(self) -> FloatArray:
        return np.asarray(self.params.sensor_noise) * self._rng_sensor.standard_normal(3)

    def set_servo(self, on: bool | tuple[bool, bool, bool]) -> None:
        """Servo on (strain-gauge PI) or off (voltage mode) per actuator, without a jump."""
        flags = (on, on, on) if isinstance(on, bool) else tuple(on)
        if len(flags) != 3 or not all(isinstance(f, bool | np.bool_) for f in flags):
            raise ValueError("set_servo takes a bool or three bools")
        for i, f in enumerate(flags):
            if f and self.servo[i] < 0.5:
                # Bumpless: the integrator starts at the voltage now applied.
                err = self.targets[i] - self.gauge[i]
                self.integ[i] = self.volts[i] - self.params.servo_kp_v_per_um * err
                self.notch[i] = filters.steady_state(self.params.servo_notch, self.volts[i])
            elif not f and self.servo[i] > 0.5:
                self.voltage_set[i] = self.volts[i]
            self.servo[i] = 1.0 if f else 0.0

    def set_voltage(self, voltage_v: Sequence[float]) -> None:
        """Amplifier command (V) for actuators in voltage mode; clipped to −20…120 V."""
        v = _triple(voltage_v, "voltage_v")
        self.voltage_set = np.clip(v, self.params.voltage_min_v, self.params.voltage_max_v)

    # ----- time -----
    def steps_for(self, dt_s: float) -> int:
        """Number of servo periods in dt_s; dt_s must be a whole number of them."""
        if not (np.isfinite(dt_s) and dt_s >= 0):
            raise ValueError("require finite dt_s >= 0")
        n = round(dt_s * self.servo_rate_hz)
        if abs(n / self.servo_rate_hz - dt_s) > 1e-9:
            raise ValueError(f"dt_s={dt_s} is not a multiple of the servo period")
        return int(n)

    def _check_targets(self, targets_um: Sequence[float] | FloatArray) -> FloatArray:
        # Scalar Python: this runs every outer tick, and numpy's small-array calls cost more.
        if len(targets_um) != 3:
            raise ValueError(f"targets_um needs 3 values, got {len(targets_um)}")
        lo, hi = self.stroke.min_um, self.stroke.max_um
        t = [float(v) for v in targets_um]
        for v in t:
            if not (lo - _STROKE_TOL_UM <= v <= hi + _STROKE_TOL_UM):  # False for NaN too
                if not math.isfinite(v):
                    raise ValueError("targets_um must be finite")
                raise ValueError(f"targets_um {t} outside the stroke {lo:g}…{hi:g} µm")
        return np.array([min(max(v, lo), hi) for v in t])

    def advance(self, targets_um: Sequence[float], dt_s: float) -> PlantReadings:
        """Run the inner PI servo (10 kHz) and the mechanism for dt_s (whole servo periods)."""
        self.targets = self._check_targets(targets_um)
        n = self.steps_for(dt_s)
        if n:
            noise = self.params.strain_noise_um * self._rng_strain.standard_normal((n, 3))
            kernel.servo_run(
                n, self.targets, self.servo, self.voltage_set, noise, self.x, self.volts,
                self.integ, self.play, self.notch, self.gauge, self._ad, self._bd,
                self.thresholds_v, self.pars,
            )  # fmt: skip
            self._steps += n
            self.t_s = self._steps / self.servo_rate_hz
            self._sensor_noise = self._draw_sensor_noise()
        return self.readings()

    def run_law(
        self, law_state: FloatArray, law_config: FloatArray, out: FloatArray, dt_s: float, n: int
    ) -> None:
        """Run ``sim.control_law`` and the plant together for n outer periods of dt_s, in
        one compiled call: ``law_state`` and ``out`` (float64 vectors of the law's layout)
        are advanced in place. The noise comes from this stage's generators in the order
        ``advance`` draws it, so a fused run equals n updates each followed by ``advance``."""
        steps = self.steps_for(dt_s)
        if n <= 0:
            return
        sensor = self.true_pose_array() + self._sensor_noise
        strain_noise = self.params.strain_noise_um * self._rng_strain.standard_normal(
            (n * steps, 3)
        )
        sensor_noise = np.asarray(self.params.sensor_noise) * self._rng_sensor.standard_normal(
            (n, 3)
        )
        plant = (
            self.servo, self.voltage_set, self.x, self.volts, self.integ, self.play,
            self.notch, self.gauge, self._ad, self._bd, self.thresholds_v, self.pars,
        )  # fmt: skip
        kernel.loop_run(
            n, steps, dt_s, (law_state, law_config, out), sensor, strain_noise, sensor_noise,
            plant, self._geo,
        )  # fmt: skip
        self.targets = out[:3].copy()
        self._steps += n * steps
        self.t_s = self._steps / self.servo_rate_hz
        self._sensor_noise = sensor_noise[-1].copy()

    # ----- outputs -----
    def true_tip_um(self) -> FloatArray:
        """True tip extensions l = a u + b q (µm) of the present state."""
        out = np.empty(3)
        kernel.tip_scalar(self.x, self.volts, self.play, self.pars, out)
        return out

    def true_pose_array(self) -> FloatArray:
        """True pose (x µm, y µm, γ µrad) of the present state (``pose_from_lever``)."""
        out = np.empty(3)
        kernel.pose_scalar(self.x[:3], *self._geo, out)
        return out

    def readings(self) -> PlantReadings:
        """Current readings; no time passes and no noise is drawn."""
        out = self._out
        kernel.readings_scalar(self.x, self.volts, self.play, self.pars, self._geo, out)
        p = out.tolist()
        n = self._sensor_noise.tolist()
        g, v, s = self.gauge.tolist(), self.volts.tolist(), self.servo.tolist()
        return PlantReadings(
            t_s=self.t_s,
            strain_um=(g[0], g[1], g[2]),
            voltage_v=(v[0], v[1], v[2]),
            sensor_pose=Pose(p[0] + n[0], p[1] + n[1], p[2] + n[2]),
            true_pose=Pose(p[0], p[1], p[2]),
            true_l_um=(p[3], p[4], p[5]),
            servo_on=(s[0] > 0.5, s[1] > 0.5, s[2] > 0.5),
        )
