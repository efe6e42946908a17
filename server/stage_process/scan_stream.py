"""A scan streamed into the console's loop: the path a sample per tick through the one
control law (``Controller.stream``), open or closed loop, with or without the servo's lag
inverted (the plan's ``ServoModel``: r + m₁ ṙ + m₂ r̈).

The stage is at the path's start, settled (``server.stage_process.scans``). The feed
(``server.stage_process.stream_feed``) is queued through the gate as the scan's owner;
the loop's thread starts the stream at its next tick and ends it after the last sample
(the controller then holds there), at a halt, a fault or a stop. This thread only waits,
reporting progress and pulling the recorder's rows (what the loop saw of each sample is
read from them afterwards), and asks the stream to end when the scan is cancelled.
"""

from __future__ import annotations

from server.common.errors import FaultError
from server.stage_process.console import StageConsole
from server.stage_process.scan_record import Followed, ScanJob, TickTrace
from server.stage_process.stream_feed import (
    EndStream,
    ScanCommand,
    StartStream,
    StreamFeed,
    samples_seen,
)
from sim.scan import STREAM_CORRECTION_PER_S

POLL_S = 0.25  # loop time between progress reports
SLACK_S = 5.0  # loop time a stream may take beyond its path before it is called stuck
_STATUS = {"completed": "completed", "stopped": "cancelled", "halted": "cancelled"}


def command(console: StageConsole, owner: str, cmd: ScanCommand) -> None:
    """Queue a scan's command as its owner: refused (FaultError) while halted or faulted,
    and for anyone but the run holding the stage."""
    gate = console.loop.gate
    with gate.lock:
        gate.may_act(owner)
        if gate.halted or gate.fault is not None:
            raise FaultError("the stage is halted or faulted; POST /api/reset first")
        console.loop.enqueue(cmd)


def stream(console: StageConsole, job: ScanJob, trace: TickTrace) -> Followed:
    """Stream ``job``'s trajectory (module docstring); what the loop saw."""
    servo = job.plan.servo
    zero = (0.0, 0.0, 0.0)
    ff = job.body.feedforward
    feed = StreamFeed(
        job.trajectory,
        servo.lag_s if ff else zero,
        servo.lag2_s2 if ff else zero,
        STREAM_CORRECTION_PER_S,
        job.reference,
    )
    command(console, job.owner, StartStream(feed))
    t_end = console.snapshot().t_s + job.trajectory.duration_s + SLACK_S
    asked_end = False
    while not feed.finished:
        console.wait_until(lambda s: feed.finished, POLL_S)
        trace.pull()  # the recorder keeps a minute; a path may last ten
        job.progress("streaming", min(1.0, feed.k / feed.n))
        late = console.snapshot().t_s > t_end
        if (job.cancel.is_set() or late) and not asked_end:
            why = "cancelled by request" if job.cancel.is_set() else "the stream did not end"
            console.loop.enqueue(EndStream(why))
            asked_end = True
    status = _STATUS.get(feed.status, "failed")
    message = feed.reason if feed.status != "halted" else "stopped by a halt"
    if feed.status == "stopped" and not job.cancel.is_set():
        status = "failed"
    console.wait_until(lambda s: s.t_s > feed.t0_s + feed.k * feed.period_s, 1.0)
    trace.pull()  # the row after the last sample's, which holds its targets
    measured, true, targets = samples_seen(trace.rows(), feed.t0_s, feed.period_s, feed.n, feed.k)
    return Followed(
        status=status,
        message=message,
        samples=min(feed.k, feed.n),
        measured=measured,
        true=true if console.stage.info.has_truth else None,
        targets=targets,
        skipped=feed.skipped,
        t0_s=feed.t0_s,
    )
