"""The ``microstage`` command line: ``serve``, ``experiment <name>``, ``emulate``, ``gcs``.

Adding a command means adding a module: top-level commands are listed in
``COMMAND_MODULES``; experiments are the modules of ``server.cli.experiments`` registered,
with their help texts, in ``server.cli.experiments.EXPERIMENTS`` (imported only when run).
Each command module provides the ``Command`` protocol below.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from typing import NoReturn, Protocol, cast

COMMAND_MODULES: tuple[str, ...] = (
    "server.cli.experiment",
    "server.cli.serve",
    "server.cli.health",
    "server.cli.emulate",
    "server.cli.gcs",
)


class Command(Protocol):
    NAME: str
    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def main(self, args: argparse.Namespace) -> int: ...


def _load(module_name: str) -> Command | None:
    try:
        return cast(Command, importlib.import_module(module_name))
    except ModuleNotFoundError as exc:
        if exc.name == module_name:  # a command not written yet, not a broken import
            return None
        raise


def _modules_for(argv: Sequence[str] | None) -> tuple[str, ...]:
    """Only the named command's module when argv names one (``server.cli.<NAME>``): the
    web server's imports alone cost an experiment run ~0.3 s. Else all, for --help."""
    args = sys.argv[1:] if argv is None else argv
    first = next((a for a in args if not a.startswith("-")), None)
    named = tuple(m for m in COMMAND_MODULES if m.rsplit(".", 1)[-1] == first)
    return named or COMMAND_MODULES


def build_parser(modules: Sequence[str] = COMMAND_MODULES) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microstage", description="Console of the 3RRR compliant micromotion stage."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in modules:
        cmd = _load(name)
        if cmd is None:
            continue
        p = sub.add_parser(cmd.NAME, help=cmd.HELP, description=cmd.HELP)
        cmd.add_arguments(p)
        p.set_defaults(_command=cmd)
    return parser


# Read by OpenBLAS (numpy's BLAS) when numpy loads: its default pool of one thread per core
# costs a CLI process ~0.1 s of CPU to start, for matrices of 3x3 to 6x6 that one thread
# multiplies faster. A value the user set is kept.
_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _one_blas_thread() -> None:
    """One BLAS thread unless the environment says otherwise; before numpy is imported."""
    for var in _BLAS_THREAD_VARS:
        os.environ.setdefault(var, "1")


def main(argv: Sequence[str] | None = None) -> int:
    _one_blas_thread()  # before the command modules import numpy
    args = build_parser(_modules_for(argv)).parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    command = cast(Command, args._command)
    return command.main(args)


def exit_process(code: int) -> NoReturn:
    """End a CLI process that has done its work, without the interpreter's teardown: freeing
    every module and object the OS frees at once costs a short run ~30 ms of CPU (~10 % of
    a 200-point random-points). The exit handlers still run (``atexit``: logging's flush,
    temporary files) and stdio is flushed; with other threads alive, or a stdout that
    cannot be flushed (a closed pipe), the ordinary ``sys.exit``. For a process's entry
    only (``python -m server.cli``): a caller of ``main`` keeps its interpreter."""
    import atexit
    import threading

    if threading.active_count() == 1:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):  # let the interpreter report it as it would
            sys.exit(code)
        atexit._run_exitfuncs()
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):
            sys.exit(code)
        os._exit(code)
    sys.exit(code)


def console_script() -> NoReturn:
    """The ``microstage`` command's entry: ``main``, then ``exit_process`` as for
    ``python -m server.cli`` (the script is a process's entry too)."""
    exit_process(main())


if __name__ == "__main__":
    exit_process(main())
