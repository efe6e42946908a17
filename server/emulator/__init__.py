"""An E-727-class PI controller emulated around ``sim.plant``: GCS 2.0 over TCP.

``EmulatedController`` is the command set and state, ``Firmware`` what varies between
firmwares, ``Servo`` the plant on its own real-time clock, ``EmulatorServer`` the
one-client TCP server, ``Faults`` the injected faults (the ``EMU`` command).
``microstage emulate`` runs it; see ``docs/gcs.md``.
"""

from server.emulator.device import AXES, CHANNELS, IDN, PROBE_CHANNELS, EmulatedController
from server.emulator.faults import Faults
from server.emulator.firmware import Firmware
from server.emulator.servo import Servo, ServoStats
from server.emulator.tcp import EmulatorServer

__all__ = [
    "AXES",
    "CHANNELS",
    "IDN",
    "PROBE_CHANNELS",
    "EmulatedController",
    "EmulatorServer",
    "Faults",
    "Firmware",
    "Servo",
    "ServoStats",
]
