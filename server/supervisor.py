"""``microstage serve``'s supervisor: it starts the stage process, then the web process, and
restarts whichever dies.

Who restarts whom (Klipper's host and Moonraker, Jupyter's server and kernels): only this
parent restarts. A dead web process is started again and finds the stage process as it
was (pid, ticks, setpoint, pose). A dead stage process is started again *halted*: it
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

from server import ipc
from server.settings import ENV_PREFIX, OTHER_VARIABLES, Settings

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
        elif isinstance(value, bool):
            value = "true" if value else "false"
        env[ENV_PREFIX + name.upper()] = str(value)
    return env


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
    """Runs the two processes until SIGTERM or SIGINT."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.ipc_dir = Path(tempfile.mkdtemp(prefix="microstage-"))
        self.stage = Child("stage", "server.stage_process")
        self.web = Child("web", "server.web_process")
        self._done = threading.Event()

    def _env(self, start_halted: bool) -> dict[str, str]:
        env = {
            k: v
            for k, v in os.environ.items()
            if not k.startswith(ENV_PREFIX) or k in OTHER_VARIABLES
        }
        env.update(
            settings_environment(self.settings, ipc_dir=self.ipc_dir, start_halted=start_halted)
        )
        return env

    def _start_stage(self, halted: bool) -> bool:
        (self.ipc_dir / ipc.COMMAND_SOCKET).unlink(missing_ok=True)
        self.stage.start(self._env(start_halted=halted))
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
            self.web.start(self._env(start_halted=False))
            while not self._done.wait(_POLL_S):
                self._watch()
            return 0
        finally:
            self.web.stop()
            self.stage.stop()
            shutil.rmtree(self.ipc_dir, ignore_errors=True)
            log.info("shut down: both processes stopped, the device holds its targets")

    def _watch(self) -> None:
        code = self.web.exited()
        if code is not None:
            log.error("web process exited (%s); restarting it, the stage keeps running", code)
            self._done.wait(self.web.backoff())
            self.web.restarts += 1
            self.web.start(self._env(start_halted=False))
        code = self.stage.exited()
        if code is not None:
            log.error("stage process exited (%s); restarting it halted", code)
            self._done.wait(self.stage.backoff())
            self.stage.restarts += 1
            if not self._start_stage(halted=True):
                log.error("the restarted stage process did not come up; trying again")
