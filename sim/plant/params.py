"""Parameters of the simulated stage, with units in every name and the reason for each value.

The defaults describe the paper's set-up (section 4): three Tokin AE0505D16 stacks on PI
amplifiers (−20…120 V, 30 W), strain gauges, three eddyNCDT 3700 probes, a dSPACE
board running the strain-gauge PI servo. Values the paper does not give are chosen to be
plausible for that hardware and to reproduce what the paper measured (eq. 5, Table III);
``docs/simulation.md`` justifies each one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim import filters, paper
from sim.types import FloatArray
from sim.workspace import DEFAULT_STROKE, StrokeRange

__all__ = ["DEFAULT_STROKE", "PlantParams"]


@dataclass(frozen=True)
class PlantParams:
    """Everything the simulated stage is built from; frozen, so a stage never drifts."""

    # --- PZT stack (Tokin AE0505D16 class, 5 x 5 x 20 mm) ---
    free_stroke_um: float = 15.0  # unloaded extension from 0 V to the amplifier maximum
    stack_stiffness_n_per_um: float = 48.9  # blocking force ~850 N / free stroke ~17.4 µm
    # Compliance between stack and lever (base, preload contact): the PZT sees eq. 4
    # through it, and it is why the measured Jacobian is ~0.43 of eq. 3 (DESIGN.md).
    base_stiffness_n_per_um: float = 23.0
    # Prandtl–Ishlinskii hysteresis: weight of the play operators against the linear
    # (zero-threshold) part; 0.24 gives a major-loop width of ~12 % of stroke.
    hysteresis_weight: float = 0.24
    hysteresis_operators: int = 6
    # --- amplifier (PI, −20…120 V, 30 W) ---
    voltage_min_v: float = paper.AMPLIFIER_VOLTAGE_RANGE_V[0]
    voltage_max_v: float = paper.AMPLIFIER_VOLTAGE_RANGE_V[1]
    amplifier_power_w: float = paper.AMPLIFIER_POWER_W
    stack_capacitance_uf: float = 1.4  # AE0505D16 datasheet order of magnitude
    # --- strain gauge and the inner PI servo on it ---
    servo_rate_hz: float = 10_000.0
    # Integral-only servo through a notch: a proportional term kicks the voltage at each
    # new target and rings the ζ = 0.02 modes; with the notch on the modes the integral
    # can be 2.5x higher (~150 Hz) and keep a gain margin of 2 (docs/simulation.md).
    servo_kp_v_per_um: float = 0.0
    servo_ki_v_per_um_s: float = 10_000.0
    servo_notch_hz: float = 1400.0  # between the 1.27 and 1.43 kHz modes; 0 = no notch
    servo_notch_zeta_zero: float = 0.1  # depth ζ_z/ζ_p = −20 dB
    servo_notch_zeta_pole: float = 1.0  # wide: covers both modes and the hysteresis spread
    strain_noise_um: float = 0.002  # rms per sample, full-bridge conditioner
    # Gauge reading vs tip extension: a smooth curve orthogonal to a straight line over the
    # stroke (so eq. 5 stays the best fit), peak deviation ~2 % of stroke; per actuator.
    input_nonlinearity: tuple[float, float, float] = (0.09, -0.08, 0.07)
    # Rotation gain drops when limbs push together (γ·(1 − κ·Σ l_i l_j / S²)): invisible
    # to single-PZT sweeps, it is the rotation-gain mismatch of Table III's open loop.
    rotation_coupling: float = 0.017
    # --- mechanism ---
    jacobian: FloatArray = field(default_factory=lambda: paper.JACOBIAN_EXPERIMENTAL.copy())
    stiffness_n_per_m: FloatArray = field(default_factory=lambda: paper.STIFFNESS_N_PER_M.copy())
    platform_mass_kg: float = 0.040  # aluminium end-effector platform with bolts
    platform_inertia_kg_m2: float = 1.35e-5  # ~ m r² / 2 with r ≈ 26 mm
    lever_mass_kg: float = 0.010  # levers and links, lumped at each lever input
    damping_ratio: float = 0.02  # light structural damping of a monolithic flexure
    # --- eddy-current probes (eddyNCDT 3700 class): rms noise of one pose reading ---
    sensor_noise: tuple[float, float, float] = (0.025, 0.012, 0.14)  # x µm, y µm, γ µrad
    stroke: StrokeRange = DEFAULT_STROKE

    def __post_init__(self) -> None:
        positive = (
            "free_stroke_um",
            "stack_stiffness_n_per_um",
            "base_stiffness_n_per_um",
            "amplifier_power_w",
            "stack_capacitance_uf",
            "servo_rate_hz",
            "platform_mass_kg",
            "platform_inertia_kg_m2",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"require {name} > 0")
        if not self.voltage_max_v > self.voltage_min_v:
            raise ValueError("require voltage_max_v > voltage_min_v")
        if not 0.0 <= self.hysteresis_weight < 1.0:
            raise ValueError("require 0 <= hysteresis_weight < 1")
        if not self.hysteresis_operators >= 1:
            raise ValueError("require hysteresis_operators >= 1")
        if not 0.0 < self.damping_ratio < 1.0:
            raise ValueError("require 0 < damping_ratio < 1")
        filters.notch(  # raises on a notch the servo rate cannot hold
            self.servo_notch_hz,
            self.servo_notch_zeta_zero,
            self.servo_notch_zeta_pole,
            self.servo_rate_hz,
        )
        if min(self.sensor_noise) < 0 or self.strain_noise_um < 0:
            raise ValueError("noise levels must be >= 0")
        for name in ("jacobian", "stiffness_n_per_m"):
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.shape != (3, 3) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be a finite 3x3 matrix")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def servo_period_s(self) -> float:
        return 1.0 / self.servo_rate_hz

    @property
    def servo_notch(self) -> filters.Biquad:
        """The inner servo's notch as discrete biquad coefficients at the servo rate."""
        return filters.notch(
            self.servo_notch_hz,
            self.servo_notch_zeta_zero,
            self.servo_notch_zeta_pole,
            self.servo_rate_hz,
        )

    @property
    def slew_v_per_s(self) -> float:
        """Current-limited slew: I_max = P / V_max charges the stack at I / C."""
        current_a = self.amplifier_power_w / max(abs(self.voltage_max_v), abs(self.voltage_min_v))
        return current_a / (self.stack_capacitance_uf * 1e-6)

    @property
    def tip_gain(self) -> float:
        """Share of the free extension the tip keeps against the base spring alone."""
        kp, kb = self.stack_stiffness_n_per_um, self.base_stiffness_n_per_um
        return kp / (kp + kb)
