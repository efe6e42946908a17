"""The emulator's TCP server: one client at a time, as an E-7xx controller has it.

A second connection while one is open is accepted and closed at once (the client sees the
link close rather than a silent socket); with ``Firmware.refuse_reconnect_s`` so is one that
comes that soon after the last link ended (PIPython issue 8 reports a reconnect right
after a failed connection failing). A command line longer than the firmware's input
buffer (``input_line_bytes``) is not executed and stores error 3.

Each client gets a reader thread, which splits the byte stream into lines and single-byte
commands and executes them in the order they arrive (so #24 acts at once, and after every
command sent before it; the commands of one arrival at one instant of the servo, see
``Session._run_chunk``), and a sender thread, which sends the answers through the faults
(latency, dropped answers): a slow answer delays the answers behind it, never the
execution of a stop. The controller's state outlives a connection: a client that
reconnects finds the targets it left.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import socket
import threading
import time

from server.emulator.device import EmulatedController
from server.gcs.framing import ENCODING, MAX_LINE_BYTES, SINGLE_BYTES

log = logging.getLogger(__name__)
_EOF = object()
CHUNK_LOCK_LINES = 32  # the most lines of one recv run before the servo gets its turn


def encode_answer(lines: list[str]) -> bytes:
    """Answer lines as GCS frames them: every line but the last ends in space + LF."""
    return (" \n".join(lines) + "\n").encode(ENCODING, errors="replace")


class Session:
    """One connected client: reader and worker threads around the shared controller."""

    def __init__(self, sock: socket.socket, device: EmulatedController) -> None:
        self.sock = sock
        self.device = device
        self.closed = threading.Event()
        self.closed_at = math.inf  # monotonic time the link ended
        self._queue: queue.Queue[object] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name="emulator-reader", daemon=True)
        self._worker = threading.Thread(target=self._work, name="emulator-sender", daemon=True)

    def start(self) -> None:
        self._reader.start()
        self._worker.start()

    def close(self) -> None:
        if self.closed.is_set():
            return
        self.closed_at = time.monotonic()
        self.closed.set()
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()
        self._queue.put(_EOF)

    def join(self, timeout_s: float) -> None:
        for t in (self._reader, self._worker):
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout_s)

    # ----- reader: bytes to commands, executed in order as they arrive -----
    def _read(self) -> None:
        pending = bytearray()
        while not self.closed.is_set():
            try:
                data = self.sock.recv(65_536)
            except OSError:
                break
            if not data:
                break
            self._run_chunk(data, pending)
        self.close()

    def _run_chunk(self, data: bytes, pending: bytearray) -> None:
        """The commands of what one ``recv`` brought, run at one instant of the servo: the
        plant brought to the moment they arrived (``Servo.sync``), then held there while
        they run, so a tick's write (``MOV``, ``POS?``, ``TSP?``, ``VOL?``) is answered from
        one state, as a controller's command task answers it within a servo cycle. With
        the lock taken per line, a thread switch or a garbage collection in this process
        let the servo run milliseconds between ``POS?`` and ``TSP?`` (the probes read a
        plant that had moved on from the gauges'), and without the sync a reading was of
        the servo thread's last 1 ms chunk, so a move's first milliseconds jittered by a
        chunk. Lines, not time, bound the hold (``CHUNK_LOCK_LINES``): a long upload does
        not starve the servo, and a pause inside a tick's write cannot split it."""
        servo = self.device.servo
        lock = servo.lock
        lock.acquire()
        try:
            servo.sync()
            lines = 0
            for byte in data:
                if byte in SINGLE_BYTES:
                    self._command(byte)
                elif byte == 0x0A:
                    self._command(bytes(pending))
                    pending.clear()
                else:
                    if len(pending) <= MAX_LINE_BYTES:
                        pending.append(byte)
                    continue
                if self.closed.is_set():
                    break
                lines += 1
                if lines >= CHUNK_LOCK_LINES:
                    lock.release()  # the servo's turn
                    lock.acquire()
                    servo.sync()
                    lines = 0
        finally:
            lock.release()

    def _command(self, item: int | bytes) -> None:
        with self.device.servo.lock:
            cut = self.device.faults.take_disconnect()
        if cut:
            log.info("fault injection: disconnecting the client")
            self.close()
            return
        answer = self._execute(item)
        if answer is not None:
            self._queue.put(answer)

    def _execute(self, item: int | bytes) -> bytes | None:
        if isinstance(item, int):
            raw = self.device.execute_byte(item)
            return None if raw is None else raw + b"\n"
        if len(item) > self.device.firmware.input_line_bytes:
            with self.device.servo.lock:
                self.device.error = 3
            return None
        lines = self.device.execute(item.decode(ENCODING, errors="replace"))
        return None if lines is None else encode_answer(lines)

    # ----- worker: answers out, through the faults -----
    def _work(self) -> None:
        while True:
            answer = self._queue.get()
            if not isinstance(answer, bytes) or self.closed.is_set():
                return
            with self.device.servo.lock:
                drop = self.device.faults.take_drop()
                latency_s = self.device.faults.latency_s
            if drop:
                log.info("fault injection: answer dropped")
                continue
            if latency_s > 0 and self.closed.wait(latency_s):
                return
            try:
                self.sock.sendall(answer)
            except OSError:
                self.close()
                return


class EmulatorServer:
    """Listens on ``host:port`` (port 0 picks a free one: read ``.port``) for one client."""

    def __init__(self, device: EmulatedController, host: str = "127.0.0.1", port: int = 50000):
        self.device = device
        self.host = host
        self.requested_port = port
        self.port = port
        self.session: Session | None = None
        self.connections = 0
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    def start(self) -> None:
        """Start the controller's servo and listen; returns once the port is bound."""
        listener = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self.requested_port))
        listener.listen(4)
        self.port = listener.getsockname()[1]
        self._listener = listener
        self.device.start()
        self._thread = threading.Thread(target=self._accept, name="emulator-accept", daemon=True)
        self._thread.start()
        log.info("E-727 emulator listening on %s:%d", self.host, self.port)

    def stop(self) -> None:
        """Close the client and the listener, stop the servo (as a power-off would)."""
        self._stopping.set()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.shutdown(socket.SHUT_RDWR)
            self._listener.close()
        if self.session is not None:
            self.session.close()
            self.session.join(2.0)
        if self._thread is not None:
            self._thread.join(2.0)
        self.device.stop()

    def drop_client(self) -> None:
        """Cut the present client's link (as a pulled cable would)."""
        if self.session is not None:
            self.session.close()

    def _accept(self) -> None:
        assert self._listener is not None
        while not self._stopping.is_set():
            try:
                sock, peer = self._listener.accept()
            except OSError:
                return
            if self.session is not None and not self.session.closed.is_set():
                log.warning("refusing a second connection from %s: one client at a time", peer)
                sock.close()
                continue
            wait_s = self.device.firmware.refuse_reconnect_s
            if self.session is not None and time.monotonic() - self.session.closed_at < wait_s:
                log.warning("refusing %s: the last link ended less than %g s ago", peer, wait_s)
                sock.close()
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.connections += 1
            log.info("client %s connected", peer)
            self.session = Session(sock, self.device)
            self.session.start()
