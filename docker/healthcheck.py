"""Container health probe: stdlib only, so it starts in tens of milliseconds.

``healthcheck.py`` asks the console's ``/api/health`` on the port of ``MICROSTAGE_PORT``
(default 8000), sending ``MICROSTAGE_TOKEN`` when set. HTTP 200 is healthy; 401 is too
(the server is up and guarding itself; a generated token is not in the environment).
``healthcheck.py --listening PORT`` only checks that a socket listens on PORT (from
/proc/net/tcp*), for a service such as the GCS emulator that accepts one TCP client at a
time, which a connecting probe would take from the console.

Exit 0 when healthy, 1 when not, 2 on a bad setting. Run it as ``python -I -S`` so that
no site-packages are scanned.
"""

from __future__ import annotations

import http.client
import os
import sys
from collections.abc import Iterable, Mapping

ALIVE = (200, 401)
_LISTEN = "0A"  # TCP_LISTEN in the st column of /proc/net/tcp
_PROC_TABLES = ("/proc/net/tcp", "/proc/net/tcp6")


def probe_host(environ: Mapping[str, str]) -> str:
    """Where to reach the console from inside its container: loopback for a wildcard bind."""
    host = environ.get("MICROSTAGE_HOST", "").strip()
    if host in ("", "0.0.0.0", "localhost"):
        return "127.0.0.1"
    return "::1" if host == "::" else host


def probe_port(environ: Mapping[str, str]) -> int:
    """The console's TCP port as ``microstage serve`` reads it (MICROSTAGE_PORT, else 8000)."""
    raw = environ.get("MICROSTAGE_PORT", "").strip() or "8000"
    port = int(raw)  # ValueError names the bad text
    if not 1 <= port <= 65535:
        raise ValueError(f"MICROSTAGE_PORT={raw!r}: require 1 <= port <= 65535")
    return port


def check_http(environ: Mapping[str, str], timeout_s: float) -> tuple[bool, str]:
    """GET /api/health once; healthy on 200 or 401."""
    host, port = probe_host(environ), probe_port(environ)
    token = environ.get("MICROSTAGE_TOKEN", "")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    conn = http.client.HTTPConnection(host, port, timeout=timeout_s)
    try:
        conn.request("GET", "/api/health", headers=headers)
        reply = conn.getresponse()
        body = reply.read(200).decode("utf-8", "replace")
    except OSError as exc:
        return False, f"no answer from {host}:{port}: {exc}"
    finally:
        conn.close()
    return reply.status in ALIVE, f"{host}:{port}/api/health: HTTP {reply.status} {body}"


def listening_ports(table_lines: Iterable[str]) -> set[int]:
    """Local ports in LISTEN state in the lines of a /proc/net/tcp or tcp6 table."""
    ports: set[int] = set()
    for line in table_lines:
        fields = line.split()
        if len(fields) > 3 and fields[3] == _LISTEN and ":" in fields[1]:
            ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def check_listening(port: int, tables: Iterable[str] = _PROC_TABLES) -> tuple[bool, str]:
    """Whether any socket of this network namespace listens on ``port``."""
    found: set[int] = set()
    for path in tables:
        try:
            with open(path, encoding="ascii") as table:
                found |= listening_ports(table)
        except FileNotFoundError:  # no IPv6 in this namespace
            continue
    ok = port in found
    return ok, f"port {port} {'listening' if ok else 'not listening'}"


def main(argv: list[str], environ: Mapping[str, str]) -> int:
    try:
        if argv[:1] == ["--listening"] and len(argv) == 2:
            ok, detail = check_listening(int(argv[1]))
        elif not argv:
            ok, detail = check_http(environ, timeout_s=2.0)
        else:
            print("usage: healthcheck.py [--listening PORT]", file=sys.stderr)
            return 2
    except ValueError as exc:
        print(f"healthcheck: {exc}", file=sys.stderr)
        return 2
    print(detail)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], os.environ))
