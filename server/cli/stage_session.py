"""``--stage NAME`` for ``microstage experiment``: the session the protocols run on.

``sim`` (default) is the simulator's compiled stepper, a fresh stage per series as the
paper's figures assume. Any other backend (``gcs``: ``microstage emulate`` or hardware) is
the console's control loop on the wall clock, built by the stage process's own builder
(``server.stage_process.console.build_console``) from the data directory, so an experiment
runs with the calibration and the tuning the console has applied; one stage for the whole
experiment, commanded through the loop's public API as a run would be.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from server.stage_process.backends import registry as backends
from sim.engine import StageSession

SessionFactory = Callable[[], StageSession]
SIMULATOR = "sim"  # the compiled stepper on a virtual clock, not the live console's loop


def add_stage_arguments(parser: argparse.ArgumentParser) -> None:
    backends.add_arguments(parser)
    parser.set_defaults(stage=SIMULATOR)
    parser.add_argument(
        "--data-dir", type=Path, default=Path("data"),
        help="a live stage: the console's data directory, whose applied calibration and "
        "saved tuning the experiment uses (default ./data)",
    )  # fmt: skip


def live(args: argparse.Namespace) -> bool:
    """Whether the experiment runs on a live stage (not the simulator's compiled stepper)."""
    return bool(args.stage != SIMULATOR)


@contextmanager
def live_session(args: argparse.Namespace) -> Iterator[StageSession]:
    """The console's control loop on the wall clock around the stage ``args`` name."""
    from server.common.events import EventBus
    from server.common.settings import Settings
    from server.stage_process.console import build_console
    from server.stage_process.session import LoopSession

    settings = Settings(stage=args.stage, data_dir=args.data_dir, view3d=False, realtime=False,
                        stage_options=backends.options_from_args(args, args.stage))  # fmt: skip
    backends.options(settings)  # a missing option is named before anything is opened
    loop = build_console(settings, EventBus(None))
    if not loop.connect():
        loop.stop()
        raise ValueError(f"cannot reach the {args.stage} stage: {loop.snapshot().fault}")
    loop.start()
    try:
        yield LoopSession(loop, "cli:experiment")
    finally:
        loop.stop()


@contextmanager
def sessions(args: argparse.Namespace) -> Iterator[SessionFactory | None]:
    """None for the simulator (each experiment makes its fresh stages), else a factory
    returning the one live session."""
    if not live(args):
        backends.options_from_args(args, SIMULATOR)  # another backend's flag is an error
        yield None
        return
    with live_session(args) as session:
        yield lambda: session
