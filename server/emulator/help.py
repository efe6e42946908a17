"""The emulated controller's help answers: ``HLP?`` (its commands) and ``HDR?`` (its data
recorder's options and triggers).

Their layout follows the E-727 manual's description of them (a line per command; for
``HDR?``, ``#RecordOptions`` and ``#TriggerOptions`` sections of ``N=description`` lines;
``end of help`` last). The wording is ours: the exact text of a real unit's answers is open
(``docs/gcs.md``), and the survey brings it back from a lab.
"""

from __future__ import annotations

from server.emulator.firmware import Firmware

COMMANDS = {
    "*IDN?": "Get Device Identification",
    "#5": "Request Motion Status",
    "#7": "Request Controller Ready Status",
    "#9": "Get Wave Generator Status",
    "#24": "Stop All Axes",
    "ATZ": "Set Automatic Zero Point Calibration",
    "ATZ?": "Get State Of Automatic Zero Point Calibration",
    "CCL?": "Get Command Level",
    "CSV?": "Get Current Syntax Version",
    "DRC": "Set Data Recorder Configuration",
    "DRC?": "Get Data Recorder Configuration",
    "DRL?": "Get Number Of Recorded Points",
    "DRR?": "Get Recorded Data Values",
    "DRT": "Set Data Recorder Trigger Source",
    "DRT?": "Get Data Recorder Trigger Source",
    "ERR?": "Get Error Number",
    "GWD?": "Get Wave Table Data",
    "HDR?": "Get All Data Recorder Options",
    "HLP?": "Get List Of Available Commands",
    "HLT": "Halt Motion Smoothly",
    "MOV": "Set Target Position",
    "MOV?": "Get Target Position",
    "ONT?": "Get On-Target State",
    "OVF?": "Get Overflow State",
    "POS?": "Get Real Position",
    "RTR": "Set Record Table Rate",
    "RTR?": "Get Record Table Rate",
    "SAI?": "Get List Of Current Axis Identifiers",
    "SPA": "Set Volatile Memory Parameters",
    "SPA?": "Get Volatile Memory Parameters",
    "STP": "Stop All Axes",
    "SVO": "Set Servo Mode",
    "SVO?": "Get Servo Mode",
    "TMN?": "Get Minimum Commandable Position",
    "TMX?": "Get Maximum Commandable Position",
    "TNR?": "Get Number Of Record Tables",
    "TPC?": "Get Number Of Output Signal Channels",
    "TSC?": "Get Number Of Input Signal Channels",
    "TSP?": "Get Input Signal Position Value",
    "TWG?": "Get Number Of Wave Generators",
    "VCO": "Set Velocity Control Mode",
    "VCO?": "Get Velocity Control Mode",
    "VOL?": "Get Voltage Of Output Signal Channel",
    "WAV": "Set Waveform Definition",
    "WGC": "Set Number Of Wave Generator Cycles",
    "WGC?": "Get Number Of Wave Generator Cycles",
    "WGO": "Set Wave Generator Start/Stop Mode",
    "WGO?": "Get Wave Generator Start/Stop Mode",
    "WMS?": "Get Maximum Number Of Wave Table Points",
    "WOS": "Set Wave Generator Output Offset",
    "WOS?": "Get Wave Generator Output Offset",
    "WSL": "Set Connection Of Wave Table To Wave Generator",
    "WSL?": "Get Connection Of Wave Table To Wave Generator",
    "WTR": "Set Wave Generator Table Rate",
    "WTR?": "Get Wave Generator Table Rate",
}
RECORD_OPTIONS = {
    1: "Commanded Position of axis",
    2: "Actual Position of axis",
    3: "Position Error of axis",
    7: "Control Voltage of output signal channel",
}
TRIGGERS = {
    0: "Default setting (recording starts with WGO)",
    1: "Any command changing position (e.g. MOV)",
    2: "Next command, resets trigger after execution",
    3: "External trigger input",
    4: "Immediately",
    6: "Next command changing position, resets trigger after execution",
}


def help_lines(firmware: Firmware) -> list[str]:
    """``HLP?``: the commands this firmware has, one per line."""
    skip = {"OVF?"} if not firmware.has_overflow else set()
    skip |= {"HDR?"} if not firmware.has_hdr else set()
    lines = ["The following commands are available:"]
    lines += [f"{name} {text}" for name, text in COMMANDS.items() if name not in skip]
    return [*lines, "end of help"]


def hdr_lines(firmware: Firmware) -> list[str]:
    """``HDR?``: the record options and trigger sources of this firmware."""
    lines = ["#RecordOptions"]
    lines += [f"{k}={RECORD_OPTIONS[k]}" for k in firmware.record_options if k in RECORD_OPTIONS]
    lines.append("#TriggerOptions")
    lines += [f"{k}={TRIGGERS[k]}" for k in firmware.triggers if k in TRIGGERS]
    return [*lines, "end of help"]
