"""``microstage experiment <name>``: the paper's figures and tables, reproduced.

Each experiment module in this package provides the ``Experiment`` protocol: it parses
its own flags, calls the pure function in ``sim/`` and renders the result as text (the
paper's values beside ours) or, with ``--json``, as one JSON document on stdout.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any, Protocol, cast

from server.cli.experiments import EXPERIMENT_MODULES

NAME = "experiment"
HELP = "reproduce the paper's figures and tables on the models and the simulated stage"


class Experiment(Protocol):
    NAME: str
    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> dict[str, Any]:
        """Compute the result as a JSON-ready dict (units in every key)."""
        ...

    def render(self, result: dict[str, Any]) -> str:
        """The result as a text table beside the paper's numbers."""
        ...


def _experiments() -> list[Experiment]:
    found = []
    for name in EXPERIMENT_MODULES:
        try:
            found.append(cast(Experiment, importlib.import_module(name)))
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
    return found


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="experiment", required=True)
    for exp in _experiments():
        p = sub.add_parser(exp.NAME, help=exp.HELP, description=exp.HELP)
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        exp.add_arguments(p)
        p.set_defaults(_experiment=exp)


def main(args: argparse.Namespace) -> int:
    exp = cast(Experiment, args._experiment)
    try:
        result = exp.run(args)
    except ValueError as exc:
        print(f"microstage experiment {exp.NAME}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a figure or file that cannot be written: say which, no traceback
        where = exc.filename if exc.filename is not None else "output"
        print(
            f"microstage experiment {exp.NAME}: error: cannot write {where}: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return 2
    if args.json:
        json.dump(result, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(exp.render(result).rstrip("\n") + "\n")
    return 0
