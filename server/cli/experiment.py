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
from collections.abc import Sequence
from typing import Any, Protocol, cast

from server.cli.experiments import EXPERIMENTS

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


class _ExperimentParser(argparse.ArgumentParser):
    """An experiment's sub-parser that imports its module only when it parses: building
    the ``experiment`` parser costs nothing, and a run imports one experiment, not all."""

    def __init__(self, *args: Any, module: str = "", **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._module = module
        self._loaded = False

    def load(self) -> Experiment:
        """Import the module and add its flags, once."""
        exp = cast(Experiment, importlib.import_module(self._module))
        if not self._loaded:
            self._loaded = True
            self.add_argument("--json", action="store_true", help="print the result as JSON")
            exp.add_arguments(self)
            self.set_defaults(_experiment=exp)
        return exp

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        self.load()
        return super().parse_known_args(args, namespace)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="experiment", required=True, parser_class=_ExperimentParser)
    for name, entry in EXPERIMENTS.items():
        sub.add_parser(name, help=entry.help, description=entry.help, module=entry.module)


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
