"""What the ``gcs`` backend tells the console about a controller it connected to: its
``StageInfo``, with what was learnt at connect (``learned``) and why the console refuses
to drive it (``refusal``)."""

from __future__ import annotations

import math

from server.common.stage_info import StageInfo
from server.gcs.learn import Facts
from server.gcs.records import RecordPlan
from server.gcs.tick import sustainable_rate_hz


def describe(
    facts: Facts,
    plan: RecordPlan,
    where: tuple[str, int, tuple[str, ...]],
    round_trip_s: tuple[float, float],
    switched: list[str],
    watch_every: int,
    connect_s: float = math.nan,
) -> StageInfo:
    """The backend's ``StageInfo``: the stroke (``TMN?``/``TMX?``), the servo rate, the
    loop rate the timed tick round trip (median, p90) sustains, the controller's record
    rate, and ``learned``: the facts, the servo axes switched on at connect, the record
    plan, the round trip and the watch."""
    host, port, channels = where
    median, p90 = round_trip_s
    servo_rate_hz = 1.0 / facts.servo_cycle_s
    learned = facts.to_json()
    learned.update(
        servo_switched_on=list(switched),
        record={
            "rate_hz": plan.rate_hz,
            "trigger": plan.trigger,
            "why": plan.why,
            "rtr_cycles": plan.rate_cycles,
            "tables": [t.name for t in plan.tables],
        },
        round_trip_ms={"median": median * 1e3, "p90": p90 * 1e3},
        watch_every_ticks=watch_every,
        connect_s=connect_s,
    )
    return StageInfo(
        kind="gcs",
        stroke=facts.stroke(),
        servo_rate_hz=servo_rate_hz,
        max_rate_hz=sustainable_rate_hz(p90, servo_rate_hz),
        probe_channels=tuple(f"TSP {c}" for c in channels),
        has_truth=False,
        identity=facts.identity,
        controller_record_hz=plan.rate_hz,
        description=(
            f"PI GCS 2.0 controller at {host}:{port}, axes {','.join(facts.axes)}, probes on "
            f"{','.join(channels)}; tick round trip {median * 1e3:.2f} ms median, "
            f"{p90 * 1e3:.2f} ms p90"
        ),
        learned=learned,
        refusal="; ".join(facts.unsafe),
    )
