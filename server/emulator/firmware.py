"""What the emulated controller is: the switches for what varies between E-727 firmwares.

The defaults follow what public records of a real E-727 show (``GCS.md``, its last
section): a 20 kHz servo cycle, the servo off at power-up, ``SPA?`` echoing an id in its
own form (``0xe000200``), 10 significant digits, analog inputs 4-7 (an ``.xxxA`` model),
the recorder triggers the manual lists, one client at a time. Each can be switched to
what another firmware does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from server.gcs.params import ANALOG_TARGET, INPUT_MATRIX, ON_TARGET_TOLERANCE, SETTLE_WINDOW

AXES = ("1", "2", "3")
GAUGE_CHANNELS = ("1", "2", "3")
ANALOG_CHANNELS = ("4", "5", "6", "7")  # analog inputs of an E-727.xxxA; probes on 4-6
PROBE_CHANNELS = ("4", "5", "6")
VENDOR = "(c)2024 microstage emulator of Physik Instrumente (PI) GmbH & Co. KG"


@dataclass(frozen=True)
class Firmware:
    """One firmware's behaviour; ``microstage emulate`` sets these from its flags."""

    servo_rate_hz: float = 20_000.0  # SPA? 0x0E000200 = 5e-05 s, as the E-727.3CDA's
    servo_on_at_power_up: bool = False
    spa_echo: str = "device"  # "device": lower case, no leading zeros; "asked": as asked
    digits: int = 10  # significant digits of numbers in answers
    analog_inputs: bool = True  # an .xxxA model: inputs 4-7 exist
    triggers: tuple[int, ...] = (0, 1, 3, 4)  # DRT trigger sources HDR? lists and DRT takes
    record_options: tuple[int, ...] = (1, 2, 3, 7)
    has_help: bool = True  # HLP? answers
    has_hdr: bool = True  # HDR? answers
    has_overflow: bool = True  # OVF? answers
    input_line_bytes: int = 256  # a longer command line is refused with error 3
    slew_um_per_ms: float = 10.0  # 0x07000200: the target's slew-rate limit
    slew_on: bool = True  # VCO: the limiter acts at power-up
    autozero_s: float = 5.0  # how long ATZ takes (MagAO-X: about a minute on hardware)
    autozero_done: bool = False  # ATZ? at power-up
    wave_table_points: int = 65_536  # WMS?: each wave table's capacity (an assumption)
    refuse_reconnect_s: float = 0.0  # a new client this soon after a link broke is refused
    serial: str = "EMU0000001"
    version: str = "0.2.0"
    parameters: dict[tuple[str, int], float] = field(default_factory=dict)  # at power-up

    def __post_init__(self) -> None:
        if not self.servo_rate_hz > 0:
            raise ValueError("require servo_rate_hz > 0")
        if self.spa_echo not in ("device", "asked"):
            raise ValueError("spa_echo is 'device' or 'asked'")
        if not 4 <= self.digits <= 17:
            raise ValueError("require 4 <= digits <= 17")
        if not self.input_line_bytes >= 32:
            raise ValueError("require input_line_bytes >= 32")
        if not self.wave_table_points >= 2:
            raise ValueError("require wave_table_points >= 2")
        if not (self.slew_um_per_ms > 0 and self.autozero_s >= 0 and self.refuse_reconnect_s >= 0):
            raise ValueError("require slew_um_per_ms > 0, autozero_s >= 0, refuse_reconnect_s >= 0")

    @property
    def model(self) -> str:
        return "E-727.3CDA" if self.analog_inputs else "E-727.3CD"

    @property
    def identity(self) -> str:
        """``*IDN?``: vendor, model, serial, firmware, as PI writes it; it says it emulates."""
        return f"{VENDOR}, {self.model}, {self.serial}, {self.version}"

    @property
    def channels(self) -> tuple[str, ...]:
        """The input channels: the gauges, and the analog inputs where the model has them."""
        return GAUGE_CHANNELS + (ANALOG_CHANNELS if self.analog_inputs else ())

    def power_up_parameters(self) -> dict[tuple[str, int], float]:
        """Every parameter's value at power-up: the identity input matrix, no analog
        target, the tolerance and settling window, then whatever ``parameters`` sets."""
        values: dict[tuple[str, int], float] = {}
        for k, axis in enumerate(AXES):
            for j, param in enumerate(INPUT_MATRIX):
                values[(axis, param)] = 1.0 if j == k else 0.0
            values[(axis, ANALOG_TARGET)] = 0.0
            values[(axis, ON_TARGET_TOLERANCE)] = 0.02
            values[(axis, SETTLE_WINDOW)] = 0.002
        for channel in ANALOG_CHANNELS if self.analog_inputs else ():
            values[(channel, ANALOG_TARGET)] = 0.0
        values.update(self.parameters)
        return values
