"""Shared helpers of the GCS tests: an emulator on a free loopback port, raw sockets, a
replayed controller, and answer strings published from real E-727s (facts, quoted).

The published answers (``../shared/GCS.md``, last section, and the open drivers it cites):
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager

from server.emulator import EmulatedController, EmulatorServer, Faults, Firmware
from server.gcs import Connection, Controller

# A published E-727.3CDA session transcript (GCS.md): identity, servo cycle, a position.
E727_IDN = "(c)2015-2018 Physik Instrumente (PI) GmbH & Co. KG, E-727.3CDA, 120040681, 14.11.01.05"
E727_SERVO_CYCLE_ANSWER = "1 0xe000200=4.999999874e-05"  # to SPA? 1 0x0E000200
E727_POS_ANSWER = "1=1.883246040e+01"  # 10 significant digits
# bliss pi_e727.py documents the MOV? answer it parses: "1=-8.45709419e+01".
BLISS_MOV_ANSWER = "1=-8.45709419e+01"
# bliss pi_gcs.py: SPA? 1 0x07000000 is answered with the id in lower case, no leading zero.
BLISS_RANGE_ANSWER_ID = "0x7000000"


@contextmanager
def running_emulator(
    faults: Faults | None = None,
    port: int = 0,
    seed: int = 0,
    firmware: Firmware | None = None,
    **device_kw: object,
) -> Iterator[EmulatorServer]:
    """An emulator as a real E-727 behaves unless ``firmware`` says otherwise."""
    device = EmulatedController(seed=seed, faults=faults, firmware=firmware, **device_kw)  # type: ignore[arg-type]
    server = EmulatorServer(device, port=port)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def closed_loop(device: EmulatedController) -> None:
    """Switch every servo on, as the console does at connect (a real unit powers up off)."""
    device.execute("SVO 1 1 2 1 3 1")
    assert device.error == 0


@contextmanager
def client_of(server: EmulatorServer, timeout_s: float = 1.0) -> Iterator[Controller]:
    link = Connection("127.0.0.1", server.port, timeout_s)
    link.connect()
    try:
        yield Controller(link)
    finally:
        link.close()


def raw_socket(server: EmulatorServer) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=2.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def read_until(sock: socket.socket, end: bytes, timeout_s: float = 2.0) -> bytes:
    """Bytes up to and including the first line that ends in ``end`` (not space + LF)."""
    sock.settimeout(timeout_s)
    data = b""
    while True:
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError(f"closed after {data!r}")
        data += chunk
        if data.endswith(end) and not data.endswith(b" " + end):
            return data


def wait_until(condition: Callable[[], bool], timeout_s: float = 5.0, what: str = "") -> float:
    """Poll ``condition`` until true; the time it took. Fails the test after ``timeout_s``."""
    t0 = time.monotonic()
    while not condition():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or condition}")
        time.sleep(0.005)
    return time.monotonic() - t0


@contextmanager
def replayed_controller(answers: Mapping[str, str]) -> Iterator[int]:
    """A TCP controller that answers recorded text: ``answers`` maps a command line to
    its answer lines (joined with LF; continuation spaces added). An unknown line gets no
    answer and stores error 2, which ``ERR?`` reads and clears, as on a real unit. The
    port it listens on."""
    listener = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve(conn: socket.socket) -> None:
        error, pending = 0, b""
        with conn:
            while not stop.is_set():
                data = conn.recv(4096)
                if not data:
                    return
                pending += data
                while b"\n" in pending:
                    line, _, pending = pending.partition(b"\n")
                    command = line.decode("cp1252").strip()
                    if command == "ERR?":
                        conn.sendall(f"{error}\n".encode())
                        error = 0
                    elif command in answers:
                        conn.sendall(
                            (" \n".join(answers[command].split("\n")) + "\n").encode("cp1252")
                        )
                    else:
                        error = 2

    def accept() -> None:
        with contextlib.suppress(OSError):
            while not stop.is_set():
                conn, _ = listener.accept()
                threading.Thread(target=serve, args=(conn,), daemon=True).start()

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        yield listener.getsockname()[1]
    finally:
        stop.set()
        listener.close()
        thread.join(2.0)
