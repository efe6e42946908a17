"""A CLI process's start-up: ``--help`` lists every experiment without importing one, a run
imports only the experiment it names, and numpy starts with one BLAS thread."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys

import pytest

from server.cli import main
from server.cli.experiments import EXPERIMENTS


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_each_module_is_the_command_it_is_registered_as(name: str) -> None:
    module = importlib.import_module(EXPERIMENTS[name].module)
    assert name == module.NAME
    assert EXPERIMENTS[name].help == module.HELP


def _modules_after(*argv: str) -> set[str]:
    """The experiment modules a fresh process has imported once it has parsed argv."""
    code = (
        "import json, sys; from server.cli import build_parser, _modules_for\n"
        "try:\n    build_parser(_modules_for(sys.argv[1:])).parse_args(sys.argv[1:])\n"
        "except SystemExit:\n    pass\n"
        "print(json.dumps(sorted(m for m in sys.modules"
        " if m.startswith(('server.cli.experiments.', 'sim.experiments.')))))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, check=True
    )
    return set(json.loads(done.stdout.splitlines()[-1]))


def test_experiment_help_lists_all_and_imports_none() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "server.cli", "experiment", "--help"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    flat = " ".join(done.stdout.split())  # argparse wraps the help texts
    for name, entry in EXPERIMENTS.items():
        assert name in flat
        assert " ".join(entry.help.split()) in flat
    assert _modules_after("experiment", "--help") == set()


def test_a_run_imports_only_its_experiment() -> None:
    loaded = _modules_after("experiment", "random-points", "--n", "1")
    assert loaded == {"server.cli.experiments.random_points", "sim.experiments.random_points"}


def test_an_experiments_own_help_shows_its_flags(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "sweep", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert all(flag in out for flag in ("--pzt", "--json"))
    assert EXPERIMENTS["sweep"].help[:20] in out


_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_THREADS_AFTER_MAIN = (
    "import io, os, sys, contextlib; from server.cli import main\n"
    "with contextlib.redirect_stdout(io.StringIO()):\n"
    "    main(['experiment', 'table1', '--json'])\n"
    "print(os.environ['OPENBLAS_NUM_THREADS'], len(os.listdir('/proc/self/task')))"
)


def _threads(code: str, blas_threads: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in _BLAS_VARS}
    if blas_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = blas_threads
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return done.stdout.split()


def test_numpy_starts_with_one_blas_thread() -> None:
    assert _threads(_THREADS_AFTER_MAIN, None) == ["1", "1"]


def test_a_blas_thread_count_the_user_set_is_kept() -> None:
    plain = "import os, numpy; print(len(os.listdir('/proc/self/task')))"
    assert _threads(_THREADS_AFTER_MAIN, "2") == ["2", *_threads(plain, "2")]


def _run_code(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_exit_process_runs_exit_handlers_and_flushes() -> None:
    done = _run_code(
        "import atexit; from server.cli import exit_process\n"
        "atexit.register(lambda: print('handler', flush=False))\n"
        "print('output', end=' ')\n"
        "exit_process(3)\n"
        "print('never')"
    )
    assert (done.returncode, done.stdout.split()) == (3, ["output", "handler"])


def test_exit_process_waits_for_other_threads() -> None:
    done = _run_code(
        "import threading, time; from server.cli import exit_process\n"
        "threading.Thread(target=lambda: (time.sleep(0.2), print('joined'))).start()\n"
        "exit_process(0)"
    )  # os._exit would end the thread before it prints; sys.exit joins it
    assert (done.returncode, done.stdout.split()) == (0, ["joined"])


def test_a_cli_process_exits_with_the_commands_code() -> None:
    ok = subprocess.run([sys.executable, "-m", "server.cli", "experiment", "table1", "--json"],
                        capture_output=True, text=True)  # fmt: skip
    assert ok.returncode == 0
    assert len(json.loads(ok.stdout)["rows"]) > 0  # the whole document, flushed
    bad = subprocess.run(
        [sys.executable, "-m", "server.cli", "experiment", "random-points", "--n", "0"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode == 2
    assert "--n must be at least 1" in bad.stderr


def test_the_microstage_script_ends_as_python_m_does() -> None:
    """The installed command's entry is the fast exit's too, with the command's code."""
    from importlib.metadata import entry_points

    (script,) = entry_points(group="console_scripts", name="microstage")
    assert script.value == "server.cli:console_script"
    code = (
        "import sys; from server.cli import console_script\n"
        "sys.argv = ['microstage', 'experiment', 'random-points', '--n', '0']\n"
        "console_script()"
    )
    bad = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "--n must be at least 1" in bad.stderr
