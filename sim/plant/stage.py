"""The simulated stage: three servoed PZT actuators driving the 3RRR mechanism.

``SimulatedStage.advance(targets, dt)`` runs the 10 kHz loop of ``sim.plant.kernel`` for
dt and returns what the hardware would report (strain gauges, amplifier voltages, the
eddy-current pose) together with the simulator's truth. Time is virtual: it passes only
inside ``advance``. Noise comes from two generators spawned from ``seed`` (gauges and
probes), so a run is reproducible and ``reset`` continues the same streams; the
compiled kernel draws them itself (``kernel.ziggurat_tables``), so a tick crosses into
compiled code once and allocates nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim import control_law, filters
from sim.plant import kernel
from sim.plant.binding import bind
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


def _pack_const(
    p: PlantParams, mech: Mechanism, thresholds_v: FloatArray, pars: FloatArray
) -> FloatArray:
    """The constant vector of ``sim.plant.kernel`` (offsets ``AD`` … ``THRESH``)."""
    k = kernel
    const = np.zeros(k.THRESH + thresholds_v.shape[0])
    const[k.AD : k.BD] = mech.ad.ravel()
    const[k.BD : k.SKEW] = mech.bd.ravel()
    const[k.SKEW : k.JG] = mech.skew.ravel()
    const[k.JG : k.HESS] = mech.geometry_jacobian.ravel()
    const[k.HESS : k.TINV] = mech.geometry_hessian.ravel()
    const[k.TINV : k.KAPPA] = np.linalg.inv(mech.transmission).ravel()
    const[k.KAPPA] = p.rotation_coupling
    const[k.SPAN] = p.stroke.max_um - p.stroke.min_um
    const[k.SENSOR_UM : k.SENSOR_UM + 3] = p.sensor_noise
    const[k.STRAIN_UM] = p.strain_noise_um
    const[k.NOPS] = thresholds_v.shape[0]
    const[k.ZIG_K : k.PARS_AT] = k.ziggurat_tables()
    const[k.PARS_AT : k.THRESH] = pars
    const[k.THRESH :] = thresholds_v
    return const


class SimulatedStage:
    """The stage of the paper, simulated; see the module docstring.

    The plant's state is one float64 vector (``kernel.X`` … ``kernel.PLAY``) and its
    constants another; ``x``, ``volts``, ``integ``, ``play``, ``notch``, ``gauge``,
    ``servo``, ``voltage_set`` and ``targets`` are views of the state, ``pars``,
    ``thresholds_v`` views of the constants.
    """

    def __init__(self, params: PlantParams | None = None, seed: int = 0) -> None:
        self.params = params if params is not None else PlantParams()
        self.mechanism = build_mechanism(self.params)
        self.stroke: StrokeRange = self.params.stroke
        self._stroke_um = (float(self.stroke.min_um), float(self.stroke.max_um))
        self._last_dt_s, self._last_steps = -1.0, 0
        self.servo_rate_hz: float = self.params.servo_rate_hz
        n_ops = self.params.hysteresis_operators
        # Play thresholds spread over half the amplifier span: loops of every size.
        span_v = self.params.voltage_max_v - self.params.voltage_min_v
        thresholds_v = 0.5 * span_v * np.arange(1, n_ops + 1) / (n_ops + 1)
        pars = _pack_pars(self.params, self.mechanism, thresholds_v)
        self._const = _pack_const(self.params, self.mechanism, thresholds_v, pars)
        k, c = kernel, self._const
        self.pars = c[k.PARS_AT : k.THRESH]
        self.thresholds_v = c[k.THRESH :]
        self._ad = c[k.AD : k.BD].reshape(6, 6)
        self._bd = c[k.BD : k.SKEW].reshape(6, 3)
        self._state = np.zeros(k.PLAY + 3 * n_ops)
        s = self._state
        self.x = s[k.X : k.VOLTS]  # lever inputs q (µm) and their rates (µm/s)
        self.volts = s[k.VOLTS : k.INTEG]
        self.integ = s[k.INTEG : k.NOTCH]
        self.notch = s[k.NOTCH : k.GAUGE].reshape(3, 2)  # the servo notch's state per actuator
        self.gauge = s[k.GAUGE : k.SERVO]
        self.servo = s[k.SERVO : k.VSET]
        self.voltage_set = s[k.VSET : k.TARGETS]
        self.targets = s[k.TARGETS : k.PROBE_NOISE]
        self._sensor_noise = s[k.PROBE_NOISE : k.SCRATCH]  # the present probe reading's noise
        self.play = s[k.PLAY :].reshape(3, n_ops)
        # The gauges' and the probes' noise streams (kernel.STRAIN_STREAM, PROBE_STREAM).
        streams = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.array([q.generate_state(1, np.uint64)[0] for q in streams])
        self._out = np.zeros(kernel.N_READ)  # scratch for the readings vector
        self._k = bind()  # the compiled kernel, loaded (or compiled) once per process
        self.reset()
        self._warm_up()

    def _warm_up(self) -> None:
        """Call each compiled kernel once on scratch state, so that loading (or compiling)
        them happens here and not in the first tick of a real-time loop."""
        state, rng = self._state.copy(), self._rng.copy()
        self._k.advance_packed(1, state, self._const, rng, np.zeros(kernel.N_READ), 0.0, 0.0, 0.0)
        self.readings()
        # The control law too: Controller.update runs it compiled once the kernel is bound.
        cl = control_law
        law = (np.zeros(cl.N_STATE), np.zeros(cl.N_CONFIG), np.zeros(cl.N_OUT))
        self._k.law_update(*law, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 1e-3)
        self._k.loop_run(0, 1, 1e-3, law, state, self._const, rng)

    # ----- state -----
    def reset(self) -> None:
        """Back to rest (0 V, servo on, demagnetised stacks); the noise streams continue."""
        self._state[:] = 0.0
        self.servo[:] = 1.0
        self.t_s = 0.0
        self._steps = 0
        self._draw_sensor_noise()

    def _draw_sensor_noise(self) -> None:
        self._k.probe_noise(self._state, self._const, self._rng)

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
        self.voltage_set[:] = np.clip(v, self.params.voltage_min_v, self.params.voltage_max_v)

    # ----- time -----
    def steps_for(self, dt_s: float) -> int:
        """Number of servo periods in dt_s; dt_s must be a whole number of them."""
        if dt_s == self._last_dt_s:  # every tick asks for the same period
            return self._last_steps
        n = self._steps_for(dt_s)
        self._last_dt_s, self._last_steps = dt_s, n
        return n

    def _steps_for(self, dt_s: float) -> int:
        if not (np.isfinite(dt_s) and dt_s >= 0):
            raise ValueError("require finite dt_s >= 0")
        n = round(dt_s * self.servo_rate_hz)
        if abs(n / self.servo_rate_hz - dt_s) > 1e-9:
            raise ValueError(f"dt_s={dt_s} is not a multiple of the servo period")
        return int(n)

    def _checked_targets(self, targets_um: Sequence[float] | FloatArray) -> Triple:
        """The targets checked against the stroke and clipped to it."""
        # Scalar Python: this runs every outer tick, and numpy's small-array calls cost more.
        if len(targets_um) != 3:
            raise ValueError(f"targets_um needs 3 values, got {len(targets_um)}")
        lo, hi = self._stroke_um
        t0, t1, t2 = float(targets_um[0]), float(targets_um[1]), float(targets_um[2])
        a, b = lo - _STROKE_TOL_UM, hi + _STROKE_TOL_UM
        if not (a <= t0 <= b and a <= t1 <= b and a <= t2 <= b):  # False for NaN too
            t = [t0, t1, t2]
            if not all(math.isfinite(v) for v in t):
                raise ValueError("targets_um must be finite")
            raise ValueError(f"targets_um {t} outside the stroke {lo:g}…{hi:g} µm")
        return (min(max(t0, lo), hi), min(max(t1, lo), hi), min(max(t2, lo), hi))

    def advance(self, targets_um: Sequence[float], dt_s: float) -> PlantReadings:
        """Run the inner PI servo (10 kHz) and the mechanism for dt_s (whole servo periods)."""
        return self._to_readings(self.advance_vector(targets_um, dt_s))

    def advance_vector(self, targets_um: Sequence[float], dt_s: float) -> FloatArray:
        """``advance`` as the kernel's readings vector (``kernel.R_*``: true pose, true tip,
        probe pose, gauge, volts, servo), for callers that build their own records.

        The vector is scratch: the next call overwrites it."""
        t0, t1, t2 = self._checked_targets(targets_um)
        n = self.steps_for(dt_s)
        self._k.advance_packed(n, self._state, self._const, self._rng, self._out, t0, t1, t2)
        if n:
            self._steps += n
            self.t_s = self._steps / self.servo_rate_hz
        return self._out

    def advance_probed(
        self, targets_um: FloatArray, dt_s: float, out: FloatArray, probes: FloatArray, zi: int
    ) -> None:
        """``advance_vector`` into ``out`` (float64, >= ``kernel.R_PROBE + 3``), then the
        probe set reads the new true pose: its raw gaps (µm) into out[R_PROBE:+3]. ``probes``
        is a ``ProbeGeometry.packed`` and a ``ProbeErrors.packed`` (``kernel.PE_N``), then
        unit normals, of which probes[zi:zi+4] are this reading's. One compiled call, the
        targets (a float64 array of 3) checked and clipped inside it: the server's exchange."""
        n = self._last_steps if dt_s == self._last_dt_s else self.steps_for(dt_s)
        lo, hi = self._stroke_um
        c, s = self._const, self._state
        if self._k.sim_exchange(n, s, c, self._rng, out, targets_um, lo, hi, _STROKE_TOL_UM,
                               probes, zi):  # fmt: skip
            self._checked_targets(targets_um)  # refused: raise with the reason
            raise ValueError(f"targets_um {targets_um} refused")  # pragma: no cover
        if n:
            self._steps += n
            self.t_s = self._steps / self.servo_rate_hz

    def run_law(
        self, law_state: FloatArray, law_config: FloatArray, out: FloatArray, dt_s: float, n: int
    ) -> None:
        """Run ``sim.control_law`` and the plant together for n outer periods of dt_s, in
        one compiled call: ``law_state`` and ``out`` (float64 vectors of the law's layout)
        are advanced in place. The noise comes from this stage's streams in the order
        ``advance`` draws it, so a fused run equals n updates each followed by ``advance``."""
        steps = self.steps_for(dt_s)
        if n <= 0:
            return
        law = (law_state, law_config, out)
        self._k.loop_run(n, steps, dt_s, law, self._state, self._const, self._rng)
        self._steps += n * steps
        self.t_s = self._steps / self.servo_rate_hz

    # ----- outputs -----
    def true_tip_um(self) -> FloatArray:
        """True tip extensions l = a u + b q (µm) of the present state."""
        self._k.readings_packed(self._state, self._const, self._out)
        return self._out[kernel.R_TIP : kernel.R_TIP + 3].copy()

    def true_pose_array(self) -> FloatArray:
        """True pose (x µm, y µm, γ µrad) of the present state (``pose_from_lever``)."""
        self._k.readings_packed(self._state, self._const, self._out)
        return self._out[kernel.R_TRUE : kernel.R_TRUE + 3].copy()

    def readings(self) -> PlantReadings:
        """Current readings; no time passes and no noise is drawn."""
        self._k.readings_packed(self._state, self._const, self._out)
        return self._to_readings(self._out)

    def _to_readings(self, vec: FloatArray) -> PlantReadings:
        p = vec.tolist()
        return PlantReadings(
            t_s=self.t_s,
            strain_um=(p[9], p[10], p[11]),
            voltage_v=(p[12], p[13], p[14]),
            sensor_pose=Pose(p[6], p[7], p[8]),
            true_pose=Pose(p[0], p[1], p[2]),
            true_l_um=(p[3], p[4], p[5]),
            servo_on=(p[15] > 0.5, p[16] > 0.5, p[17] > 0.5),
        )
