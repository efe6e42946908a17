"""``--stage sim|gcs`` for ``microstage experiment``: the session the protocols run on.

``sim`` (default) is the simulator's compiled stepper, a fresh stage per series as the
paper's figures assume. ``gcs`` is the console's control loop on the wall clock against a
PI GCS 2.0 controller at ``--gcs-address`` (``microstage emulate`` or hardware), one stage
for the whole experiment, commanded through the loop's public API as a run would be.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from sim.engine import StageSession

SessionFactory = Callable[[], StageSession]


def add_stage_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stage", choices=("sim", "gcs"), default="sim", help="default sim")
    parser.add_argument("--gcs-address", metavar="HOST:PORT", help="the GCS controller")


@contextmanager
def gcs_session(address: str | None) -> Iterator[StageSession]:
    """A control loop on the wall clock around the GCS stage at ``address``."""
    from server.engine_session import LoopSession
    from server.events import EventBus
    from server.loop import ControlLoop
    from server.settings import Settings
    from server.stages import make_stage
    from sim.controller import Controller, ControllerConfig
    from sim.kinematics import StageKinematics

    if not address:
        raise ValueError("--stage gcs needs --gcs-address HOST:PORT")
    settings = Settings(stage="gcs", gcs_address=address, view3d=False, realtime=False)
    config = ControllerConfig()
    loop = ControlLoop(
        make_stage(settings), Controller(config), StageKinematics.from_jacobian(config.jacobian),
        EventBus(None), rate_hz=settings.loop_hz, clock="wall",
    )  # fmt: skip
    snap = loop.snapshot()
    if not snap.connected:
        loop.stop()
        raise ValueError(f"cannot reach the GCS controller at {address}: {snap.fault}")
    loop.start()
    try:
        yield LoopSession(loop, "cli:experiment")
    finally:
        loop.stop()


@contextmanager
def sessions(args: argparse.Namespace) -> Iterator[SessionFactory | None]:
    """None for the simulator (each experiment makes its fresh stages), else a factory
    returning the one GCS session."""
    if args.stage == "sim":
        if args.gcs_address:
            raise ValueError("--gcs-address needs --stage gcs")
        yield None
        return
    with gcs_session(args.gcs_address) as session:
        yield lambda: session
