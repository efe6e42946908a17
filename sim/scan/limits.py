"""What a path is checked against: the PZT drive's limits and a model of the servo.

Every default is an assumption written down with where it comes from; all are settings.

``ScanLimits`` (the PZT drive, per actuator):

- ``capacitance_uf`` 1.4 µF: ``PlantParams.stack_capacitance_uf``, the Tokin AE0505D16's
  order of magnitude (section 4 names the stack; its capacitance is not in the paper).
- ``amplifier_current_a`` 0.25 A: the PI amplifiers' 30 W at their 120 V (section 4),
  the plant's current-limited slew (179 V/ms into 1.4 µF).
- ``voltage_min_v``, ``voltage_max_v`` −20 … 120 V: the amplifiers' range (section 4).
- ``slope_v_per_um`` 12.7 V/µm: volts per µm of tip extension for small changes (the play
  operators held, as after a reversal), the steepest of the simulated plant's three PZTs;
  I = C · slope · |l̇| is the current a PZT's slew l̇ needs.
- ``static_v_per_um`` 10.6 V/µm: volts per µm of extension from rest on the rising branch,
  the most the simulated plant needs (PZT2 reaches 10 µm at 105 V): V ≈ static · l.
- ``pzt_velocity_um_s`` 8000 µm/s, ``pzt_accel_um_s2`` 1.2·10⁷ µm/s²: the controller's
  move-shaping limits (``ControllerConfig``), the fastest the console drives a PZT.
- ``follow_tolerance`` (80 nm, 40 nm, 0.45 µrad): the on-target tolerance
  (``ControllerConfig``, ~3σ of one probe reading), the most of a path the stage may be
  unable to follow (see ``ServoModel``): less than the probes can tell from noise.

``ServoModel`` (the closed PZT servo seen from the stream of pose references, per DOF,
derived from the linearised plant by ``sim.scan.plant_model.servo_model``, which the
tests hold these numbers to):

- ``lag_s`` m₁ and ``lag2_s2`` m₂: the inverse of the servo's transfer function H(s)·Z(s)
  (Z the hold of the stream at the loop rate) to second order, 1 + m₁ s + m₂ s², so the
  feed-forward r + m₁ ṙ + m₂ r̈ cancels its lag up to O(s³);
- ``follow_band_hz`` (with that feed-forward) and ``plain_band_hz`` (without): the lowest
  frequency at which the tracking residual |1 − H Z F| reaches 1, i.e. where the error
  grows as large as the motion itself. The linearised loop has the flexure's modes
  (1271, 1434, 2749 Hz) and the notched servo in it; at 1 kHz its band is set by the servo.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

Triple = tuple[float, float, float]

# The closed loop's correction rate while a path streams (``Controller.start_stream``):
# along a path the model error changes all the time, so the correction's lag becomes
# tracking error; 500/s is 1.7 times the point-to-point 300/s, and the validation model
# (``ControllerConfig.closed_loop_radius``) stays stable up to ~720/s.
STREAM_CORRECTION_PER_S = 500.0


def _positive(obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        values = getattr(obj, name)
        seq = values if isinstance(values, tuple) else (values,)
        for v in seq:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"{name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")


@dataclass(frozen=True)
class ScanLimits:
    """The PZT drive's limits (module docstring for each default and its source)."""

    capacitance_uf: float = 1.4
    amplifier_current_a: float = 0.25
    voltage_min_v: float = -20.0
    voltage_max_v: float = 120.0
    slope_v_per_um: float = 12.7
    static_v_per_um: float = 10.6
    pzt_velocity_um_s: float = 8000.0
    pzt_accel_um_s2: float = 1.2e7
    follow_tolerance: Triple = (0.08, 0.04, 0.45)  # x µm, y µm, γ µrad

    def __post_init__(self) -> None:
        _positive(
            self,
            (
                "capacitance_uf",
                "amplifier_current_a",
                "slope_v_per_um",
                "static_v_per_um",
                "pzt_velocity_um_s",
                "pzt_accel_um_s2",
            ),
        )
        for name in ("voltage_min_v", "voltage_max_v"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if not self.voltage_max_v > self.voltage_min_v:
            raise ValueError("require voltage_max_v > voltage_min_v")
        tol = tuple(float(v) for v in self.follow_tolerance)
        if len(tol) != 3:
            raise ValueError("follow_tolerance needs three values (x µm, y µm, γ µrad)")
        object.__setattr__(self, "follow_tolerance", tol)
        _positive(self, ("follow_tolerance",))

    @property
    def slew_limit_um_s(self) -> float:
        """The PZT slew the amplifier's current allows: I / (C · slope)."""
        return self.amplifier_current_a / (self.capacitance_uf * 1e-6 * self.slope_v_per_um)

    def current_a(self, slew_um_s: float) -> float:
        """Amplifier current for a PZT slew: I = C dV/dt, dV/dt = slope · l̇."""
        return self.capacitance_uf * 1e-6 * self.slope_v_per_um * abs(slew_um_s)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["follow_tolerance"] = dict(
            zip(("x_um", "y_um", "gamma_urad"), self.follow_tolerance, strict=True)
        )
        return d


@dataclass(frozen=True)
class ServoModel:
    """The stage's servo as a stream of references sees it (module docstring)."""

    loop_rate_hz: float = 1000.0
    lag_s: Triple = (1.7002e-3, 1.7006e-3, 1.7063e-3)
    lag2_s2: Triple = (9.375e-7, 9.405e-7, 9.317e-7)
    follow_band_hz: Triple = (388.2, 381.4, 413.6)
    plain_band_hz: Triple = (117.1, 117.0, 117.2)
    first_mode_hz: float = 1270.9

    def __post_init__(self) -> None:
        for name in ("lag_s", "lag2_s2", "follow_band_hz", "plain_band_hz"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3:
                raise ValueError(f"{name} needs three values (x, y, γ)")
            object.__setattr__(self, name, v)
        _positive(
            self,
            (
                "loop_rate_hz",
                "lag_s",
                "lag2_s2",
                "follow_band_hz",
                "plain_band_hz",
                "first_mode_hz",
            ),
        )

    def band_hz(self, feedforward: bool, rate_hz: float) -> Triple:
        """The band the stage follows, capped at the stream's Nyquist frequency."""
        band = self.follow_band_hz if feedforward else self.plain_band_hz
        cap = 0.5 * rate_hz
        return (min(band[0], cap), min(band[1], cap), min(band[2], cap))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
