"""``microstage serve``'s supervisor: it starts the stage process, then the web process (and,
with ``--epics-prefix``, the EPICS IOC process), and restarts whichever dies.

Who restarts whom (Klipper's host and Moonraker, Jupyter's server and kernels): only this
parent restarts. A dead web process is started again and finds the stage process as it
was (pid, ticks, setpoint, pose); so is a dead IOC process, another client of the stage
process like the web process. A dead stage process is started again *halted*: it
takes its setpoint from what the device holds and waits for an operator's reset; the
web process answers 503 with the reason meanwhile and reconnects by itself. The children
get their settings in the environment, as ``MICROSTAGE_*`` variables.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from server.common.settings import ENV_PREFIX, OTHER_VARIABLES, Settings
from server.wire import framing as ipc

log = logging.getLogger(__name__)

_POLL_S = 0.05
_STAGE_READY_S = 60.0  # numba's first compile on a cold cache takes a while
_RESTART_BACKOFF_S = (0.2, 5.0)


def settings_environment(settings: Settings, **overrides: object) -> dict[str, str]:
    """The settings as ``MICROSTAGE_*`` variables a child's ``Settings()`` reads back."""
    values = {**settings.model_dump(), **overrides}
    token = settings.token_value()
    env: dict[str, str] = {}
    for name, value in values.items():
        if value is None:
            continue
        if name == "token":
            value = token
        elif isinstance(value, tuple | list):
            value = json.dumps(list(value))
        elif isinstance(value, dict):
            value = json.dumps(value)
        elif isinstance(value, bool):
            value = "true" if value else "false"
        env[ENV_PREFIX + name.upper()] = str(value)
    return env


def ended(code: int) -> str:
    """How a child ended, in words: its exit code, or the signal that killed it."""
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child, before exec: a supervisor killed with -9 takes its children along (Linux),
    as one process would have died, instead of leaving orphans that hold the port."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


class Child:
    """One supervised process and its restarts."""

    def __init__(self, name: str, module: str) -> None:
        self.name = name
        self.module = module
        self.proc: subprocess.Popen[bytes] | None = None
        self.restarts = 0
        self._backoff_s = _RESTART_BACKOFF_S[0]
        self._started = 0.0

    def start(self, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", self.module], env=env, preexec_fn=_die_with_parent
        )
        self._started = time.monotonic()
        log.info("%s process started, pid %d", self.name, self.proc.pid)

    def exited(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def backoff(self) -> float:
        """Longer waits for a child that dies soon after every start (a crash loop)."""
        if time.monotonic() - self._started > 10.0:
            self._backoff_s = _RESTART_BACKOFF_S[0]
        wait = self._backoff_s
        self._backoff_s = min(2 * self._backoff_s, _RESTART_BACKOFF_S[1])
        return wait

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.error("%s process did not stop; killing it", self.name)
            self.proc.kill()
            self.proc.wait()


class Supervisor:
    """Runs the two processes (three with an IOC) until SIGTERM or SIGINT."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.ipc_dir = Path(tempfile.mkdtemp(prefix="microstage-"))
        self.stage = Child("stage", "server.stage_process")
        self.web = Child("web", "server.web_process")
        # The IOC: a client of the stage process like the web process, only when asked.
        self.epics = Child("epics", "server.epics") if settings.epics_prefix else None
        self._done = threading.Event()

    @property
    def clients(self) -> tuple[Child, ...]:
        """The stage process's clients: restarted on their own, the stage keeps running."""
        return (self.web,) if self.epics is None else (self.web, self.epics)

    def _env(self, start_halted: bool, restarted_after: str | None = None) -> dict[str, str]:
        env = {
            k: v
            for k, v in os.environ.items()
            if not k.startswith(ENV_PREFIX) or k in OTHER_VARIABLES
        }
        overrides: dict[str, object] = {"ipc_dir": self.ipc_dir, "start_halted": start_halted}
        if restarted_after is not None:
            overrides["restarted_after"] = restarted_after
        env.update(settings_environment(self.settings, **overrides))
        return env

    def _start_stage(self, halted: bool, restarted_after: str | None = None) -> bool:
        (self.ipc_dir / ipc.COMMAND_SOCKET).unlink(missing_ok=True)
        self.stage.start(self._env(start_halted=halted, restarted_after=restarted_after))
        deadline = time.monotonic() + _STAGE_READY_S
        while not (self.ipc_dir / ipc.COMMAND_SOCKET).exists():
            if self.stage.exited() is not None or time.monotonic() > deadline:
                return False
            if self._done.wait(_POLL_S):
                return False
        return True

    def run(self) -> int:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self._done.set())
        try:
            if not self._start_stage(halted=self.settings.start_halted):
                log.error("the stage process did not come up (exit %s)", self.stage.exited())
                return 1
            for child in self.clients:
                child.start(self._env(start_halted=False))
            while not self._done.wait(_POLL_S):
                self._watch()
            return 0
        finally:
            for child in reversed(self.clients):
                child.stop()
            self.stage.stop()
            shutil.rmtree(self.ipc_dir, ignore_errors=True)
            which = "both processes" if self.epics is None else "all three processes"
            log.info("shut down: %s stopped, the device holds its targets", which)

    def _watch(self) -> None:
        for child in self.clients:
            code = child.exited()
            if code is not None:
                log.error(
                    "%s process exited (%s); restarting it, the stage keeps running",
                    child.name,
                    code,
                )
                self._done.wait(child.backoff())
                child.restarts += 1
                child.start(self._env(start_halted=False, restarted_after=ended(code)))
        code = self.stage.exited()
        if code is not None:
            log.error("stage process exited (%s); restarting it halted", code)
            self._done.wait(self.stage.backoff())
            self.stage.restarts += 1
            if not self._start_stage(halted=True, restarted_after=ended(code)):
                log.error("the restarted stage process did not come up; trying again")
