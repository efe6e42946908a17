"""docker/healthcheck.py, the image's health probe, run as the container runs it: a process.

It must stay stdlib-only (fast: no site-packages), follow MICROSTAGE_PORT, send the token,
call 200 and 401 healthy and anything else not, and check a one-client TCP service (the
GCS emulator) by its listening socket without connecting.
"""

from __future__ import annotations

import ast
import importlib.util
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import ModuleType

import pytest

PROBE = Path(__file__).resolve().parents[1] / "docker/healthcheck.py"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("healthcheck", PROBE)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


healthcheck = _module()


def probe(*args: str, **env: str) -> subprocess.CompletedProcess[str]:
    """The probe as HEALTHCHECK runs it: isolated, no site-packages."""
    return subprocess.run(
        [sys.executable, "-I", "-S", str(PROBE), *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )


class Console:
    """A stand-in console on an ephemeral loopback port answering /api/health with ``status``."""

    def __init__(self) -> None:
        self.status = 200
        self.seen_auth: list[str | None] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                outer.seen_auth.append(self.headers.get("Authorization"))
                code = outer.status if self.path == "/api/health" else 404
                self.send_response(code)
                self.end_headers()
                self.wfile.write(b'{"status":"ok"}')

            def log_message(self, *args: object) -> None:  # keep the test output clean
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=10)


@pytest.fixture
def console() -> Iterator[Console]:
    c = Console()
    yield c
    c.close()


@pytest.fixture
def bound_port() -> Iterator[int]:
    """A port bound but not listening: connections to it are refused, deterministically."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        yield s.getsockname()[1]


def test_imports_only_the_standard_library() -> None:
    tree = ast.parse(PROBE.read_text())
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    outside = {n for n in names if n.split(".")[0] not in sys.stdlib_module_names | {"__future__"}}
    assert outside == set()


@pytest.mark.parametrize(("status", "rc"), [(200, 0), (401, 0), (503, 1), (500, 1)])
def test_status_decides_health(console: Console, status: int, rc: int) -> None:
    console.status = status
    proc = probe(MICROSTAGE_PORT=str(console.port))
    assert proc.returncode == rc, proc.stdout + proc.stderr
    assert f"HTTP {status}" in proc.stdout


def test_sends_the_token_when_set(console: Console) -> None:
    assert probe(MICROSTAGE_PORT=str(console.port), MICROSTAGE_TOKEN="s3cret").returncode == 0
    assert probe(MICROSTAGE_PORT=str(console.port)).returncode == 0
    assert console.seen_auth == ["Bearer s3cret", None]


def test_nothing_listening_is_unhealthy(bound_port: int) -> None:
    proc = probe(MICROSTAGE_PORT=str(bound_port))
    assert proc.returncode == 1
    assert "no answer" in proc.stdout


@pytest.mark.parametrize("port", ["http", "0", "70000"])
def test_a_bad_port_setting_is_exit_2(port: str) -> None:
    proc = probe(MICROSTAGE_PORT=port)
    assert proc.returncode == 2
    assert port in proc.stderr


def test_wildcard_binds_are_probed_on_loopback() -> None:
    assert healthcheck.probe_host({}) == "127.0.0.1"
    assert healthcheck.probe_host({"MICROSTAGE_HOST": "0.0.0.0"}) == "127.0.0.1"
    assert healthcheck.probe_host({"MICROSTAGE_HOST": "::"}) == "::1"
    assert healthcheck.probe_host({"MICROSTAGE_HOST": "10.0.0.7"}) == "10.0.0.7"


def test_listening_mode_sees_a_listener_without_connecting(bound_port: int) -> None:
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        port = server.getsockname()[1]
        assert probe("--listening", str(port)).returncode == 0
        server.setblocking(False)
        with pytest.raises(BlockingIOError):
            server.accept()  # the probe took no connection from the one-client service
    assert probe("--listening", str(bound_port)).returncode == 1


def test_listening_ports_parse_the_proc_table() -> None:
    lines = [
        "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid",
        "   0: 00000000:C350 00000000:0000 0A 00000000:00000000 00:00000000 00000000  1000",
        "   1: 0100007F:1F40 0100007F:9C4A 01 00000000:00000000 00:00000000 00000000  1000",
    ]
    assert healthcheck.listening_ports(lines) == {50000}


def test_usage_errors_are_exit_2() -> None:
    assert probe("--listening").returncode == 2
    assert probe("--listening", "x").returncode == 2
    assert probe("--bogus").returncode == 2
