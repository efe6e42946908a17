"""The console's tick on a GCS link: its readings as one pipelined write, and the loop rate
a measured round trip sustains. Shared by the ``gcs`` backend and the survey, so the
survey times exactly the tick the console would run."""

from __future__ import annotations

import math
from collections.abc import Sequence

from server.gcs import controller as q
from server.gcs.framing import encode_command

RATE_MARGIN = 1.5  # the loop gets this much headroom over the measured round trip (p90)
RATES_HZ = (2000.0, 1000.0, 500.0, 250.0, 200.0, 100.0, 50.0, 20.0, 10.0)
SAME_UM = 1e-9  # targets this close to those sent are held already: no MOV
Triple = tuple[float, float, float]


class TickReader:
    """An idle tick's queries, ``POS?``, ``ONT?``, ``TSP?`` on the probe channels (unless
    there are none to read) and ``VOL?``, and their answers as numbers."""

    def __init__(self, axes: Sequence[str], probe_channels: Sequence[str], probes: bool = True):
        self.axes, self.probe_channels = tuple(axes), tuple(probe_channels)
        self._pos, self._ont = q.positions(axes), q.on_target(axes)
        self._tsp = q.sensor_values(probe_channels) if probes else None
        self._vol = q.voltages(axes)
        reads = (self._pos, self._ont, self._tsp, self._vol)
        self.lines = [x.line for x in reads if x is not None]

    def parse(
        self, answers: list[list[str]]
    ) -> tuple[Triple, Triple, Triple | None, tuple[bool, bool, bool]]:
        """Gauges (µm), voltages (V), probes (µm, None when not read), on target; raises
        ``ProtocolError`` for an answer that does not parse, ``ValueError`` naming a
        non-finite gauge or voltage (a probe may read NaN: the watch judges it)."""
        a, c = self.axes, self.probe_channels
        pos, ont, vol = (
            self._pos.parse(answers[0]),
            self._ont.parse(answers[1]),
            self._vol.parse(answers[-1]),
        )
        tsp = None if self._tsp is None else self._tsp.parse(answers[2])
        for name, values in (("POS?", pos), ("VOL?", vol)):
            if not all(math.isfinite(v) for v in values.values()):
                raise ValueError(f"{name} answered a non-finite value: {values}")
        probes = None if tsp is None else (tsp[c[0]], tsp[c[1]], tsp[c[2]])
        return (
            (pos[a[0]], pos[a[1]], pos[a[2]]),
            (vol[a[0]], vol[a[1]], vol[a[2]]),
            probes,
            (ont[a[0]], ont[a[1]], ont[a[2]]),
        )


def sustainable_rate_hz(p90_s: float, servo_rate_hz: float) -> float:
    """The loop rate a tick round trip of ``p90_s`` sustains with margin, rounded down to
    one of ``RATES_HZ`` (whole servo cycles per tick, and a rate the controller's gains
    were tuned for rather than whatever the link measured that second); a link slower
    than the slowest of them gets its own rate."""
    if not p90_s > 0:
        raise ValueError("require p90_s > 0")
    limit_hz = min(servo_rate_hz, 1.0 / (RATE_MARGIN * p90_s))
    return next((r for r in RATES_HZ if r <= limit_hz), limit_hz)


def move_line(
    axes: Sequence[str], targets_um: Sequence[float], last_um: Triple | None
) -> tuple[bytes, Triple] | None:
    """The ``MOV`` line for these targets (µm) and the targets as sent, or None when the
    controller holds them already (within ``SAME_UM`` of the last sent)."""
    t = (float(targets_um[0]), float(targets_um[1]), float(targets_um[2]))
    if not all(math.isfinite(v) for v in t):
        raise ValueError(f"targets must be finite, got {t}")
    if last_um is not None and all(abs(a - b) <= SAME_UM for a, b in zip(t, last_um, strict=True)):
        return None
    args: list[object] = [x for a, v in zip(axes, t, strict=True) for x in (a, v)]
    return encode_command("MOV", args), t
