"""The emulated controller's parameters (``SPA``/``SPA?``): values, protection, and the echo.

A parameter belongs to an item (an axis ``1``-``3`` or an input channel), is named by a
32-bit id given in hex (``0x0E000200``) or decimal, and is echoed by ``SPA?`` in the
firmware's own form: a real E-727 writes ``1 0xe000200=…`` whatever was asked.
"""

from __future__ import annotations

from server.emulator.firmware import ANALOG_CHANNELS, AXES, Firmware
from server.gcs.params import (
    ANALOG_TARGET,
    INPUT_MATRIX,
    INPUT_SCALE,
    ON_TARGET_TOLERANCE,
    SERVO_CYCLE,
    SETTLE_WINDOW,
    SLEW_RATE,
)

SERVO_P, SERVO_I, FEEDFORWARD, NOTCH_F, NOTCH_R = (
    0x07000300,
    0x07000301,
    0x07030600,
    0x08000100,
    0x08000101,
)
# Loop tuning and the input matrix need a higher command level (CCL 1 advanced): 60.
PROTECTED = frozenset({SERVO_CYCLE, SERVO_P, SERVO_I, FEEDFORWARD, NOTCH_F, NOTCH_R, *INPUT_MATRIX})
PER_AXIS = frozenset(
    {
        SERVO_CYCLE,
        ON_TARGET_TOLERANCE,
        SETTLE_WINDOW,
        SLEW_RATE,
        SERVO_P,
        SERVO_I,
        FEEDFORWARD,
        NOTCH_F,
        NOTCH_R,
        ANALOG_TARGET,
        *INPUT_MATRIX,
    }
)
PER_CHANNEL = frozenset({ANALOG_TARGET, *INPUT_SCALE})


class ParameterError(Exception):
    """A parameter command refused with a GCS code (1, 15, 17, 54, 60)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _id(text: str) -> int:
    t = text.strip()
    try:
        return int(t, 16) if t[:2].lower() == "0x" else int(t, 10)
    except ValueError:
        raise ParameterError(1) from None


class Parameters:
    """Every parameter's value by (item, id); the servo's own ones are read from it."""

    def __init__(self, firmware: Firmware, servo_values: dict[int, float]) -> None:
        self.firmware = firmware
        self.values = firmware.power_up_parameters()
        self.servo_values = servo_values  # read-only ones the servo owns (cycle, gains)
        for axis in AXES:
            self.values.setdefault((axis, SLEW_RATE), firmware.slew_um_per_ms)
        analog = ANALOG_CHANNELS if firmware.analog_inputs else ()
        for channel in analog:
            self.values.setdefault((channel, INPUT_SCALE[0]), 0.0)
            self.values.setdefault((channel, INPUT_SCALE[1]), 1.0)
        self._items = (*AXES, *analog)
        self.identity_matrix = self._is_identity()  # POS? is each axis's own gauge

    def key(self, item: str, param_text: str) -> tuple[str, int]:
        """The (item, id) a ``SPA``/``SPA?`` pair names: 15 no such item, 54 no such id."""
        if item not in self._items:
            raise ParameterError(15)
        param = _id(param_text)
        valid = PER_AXIS if item in AXES else PER_CHANNEL
        if param not in valid or (
            (item, param) not in self.values and param not in self.servo_values
        ):
            raise ParameterError(54)
        return item, param

    def get(self, item: str, param: int) -> float:
        if param in self.servo_values:
            return self.servo_values[param]
        return self.values[(item, param)]

    def echo(self, item: str, param: int, asked: str) -> str:
        """How ``SPA?`` names the pair in its answer."""
        if self.firmware.spa_echo == "asked":
            return f"{item} {asked}"
        return f"{item} {param:#x}"

    def set(self, pairs: list[tuple[str, int, float]]) -> None:
        """``SPA``: every pair checked (60 protected, 17 out of range) before any is set."""
        for _item, param, value in pairs:
            if param in PROTECTED:
                raise ParameterError(60)
            if param in (ON_TARGET_TOLERANCE, SETTLE_WINDOW, SLEW_RATE) and not value > 0:
                raise ParameterError(17)
            if param == ANALOG_TARGET and value not in range(0, 8):
                raise ParameterError(17)
        for item, param, value in pairs:
            self.values[(item, param)] = value
        self.identity_matrix = self._is_identity()

    def _is_identity(self) -> bool:
        rows = [self.matrix_row(a) for a in AXES]
        return all(row == [float(j == i) for j in range(len(row))] for i, row in enumerate(rows))

    def analog_target(self, axis: str) -> str | None:
        """The input channel that commands ``axis`` (0x06000500 of the axis naming a
        channel, or of a channel naming the axis), or None."""
        by_axis = int(self.values.get((axis, ANALOG_TARGET), 0.0))
        if by_axis:
            return str(by_axis)
        for channel in ANALOG_CHANNELS:
            if int(self.values.get((channel, ANALOG_TARGET), 0.0)) == int(axis):
                return channel
        return None

    def matrix_row(self, axis: str) -> list[float]:
        """The input matrix coefficients of ``axis``: its POS? is their sum over inputs."""
        return [self.values.get((axis, p), 0.0) for p in INPUT_MATRIX]
