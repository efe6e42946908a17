"""Scan paths on the stage: specs, paths sampled at a rate, verification, tracking error.

Pure numerics (no clock, no I/O). The pieces, in the order a scan uses them:

- ``ScanSpec`` (``sim.scan.spec``): pattern, frame, lines, speed; ``parse_points`` reads a
  table of points from CSV or JSON text;
- ``build_path(spec)`` → a ``Path`` (exact pose, velocity and acceleration at any time,
  C2 everywhere, at rest at both ends) and ``sample(path, rate_hz)`` → a ``Trajectory``
  (arrays and the segment table) that a control loop streams;
- ``verify(spec, rate_hz, ...)`` → a ``Verification``: the limits at every sample, the
  worst element, the violations and the time scale that fixes them;
- ``tracking_metrics(trajectory, measured, true)`` → ``TrackingMetrics``, per line and
  direction (``to_dict``: ``summary`` and ``lines``);
- ``ServoModel`` and ``ScanLimits`` (``sim.scan.limits``): what verification and the
  feed-forward assume, each default with its source; ``sim.scan.plant_model`` derives
  them from the simulated plant.
"""

from sim.scan.limits import STREAM_CORRECTION_PER_S, ScanLimits, ServoModel
from sim.scan.metrics import ErrorFigures, LineMetrics, TrackingMetrics, tracking_metrics
from sim.scan.path import Path, Trajectory, build_path, sample, slowed
from sim.scan.pieces import Segment
from sim.scan.spec import PATTERNS, Pattern, ScanSpec, TablePoint
from sim.scan.table import parse_points
from sim.scan.verdict import Peak, Verification, Violation, Where
from sim.scan.verify import verify

__all__ = [
    "PATTERNS",
    "STREAM_CORRECTION_PER_S",
    "ErrorFigures",
    "LineMetrics",
    "Path",
    "Pattern",
    "Peak",
    "ScanLimits",
    "ScanSpec",
    "Segment",
    "ServoModel",
    "TablePoint",
    "TrackingMetrics",
    "Trajectory",
    "Verification",
    "Violation",
    "Where",
    "build_path",
    "parse_points",
    "sample",
    "slowed",
    "tracking_metrics",
    "verify",
]
