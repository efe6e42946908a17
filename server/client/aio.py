"""``AsyncClient``: the console's REST API over httpx, for asyncio code (ophyd-async, bluesky).

    async with AsyncClient("http://127.0.0.1:8000") as stage:
        await stage.move(2.0, -1.0, -300.0)      # waits until on target
        print((await stage.state()).measured)

Every call raises a ``server.client.errors`` exception on refusal; the token is read from
``MICROSTAGE_TOKEN`` unless given.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, TypeVar

import httpx

from server.client import _calls
from server.client import scans as scan_calls
from server.client._calls import DEFAULT_URL, Call
from server.client.errors import RunTimeoutError
from server.client.models import Ack, Axis, CheckResult, Health, LoopMode, MoveResult, State
from server.client.runs import Run, RunSummary
from server.client.scans import Scan, ScanRequest, ScanVerification
from server.client.stream import AsyncStateStream, ws_url

T = TypeVar("T")
Finish = Callable[[Call[Any], httpx.Response], Any]


class AsyncClient:
    """An asyncio client of one console; ``async with`` it, or ``await close()`` it."""

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        token: str | None = None,
        client_name: str | None = None,
        timeout_s: float = 30.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.url = url.rstrip("/")
        self._headers = _calls.headers(token, client_name)
        self._http = httpx.AsyncClient(
            base_url=self.url, headers=self._headers, timeout=timeout_s, transport=transport
        )

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def close(self) -> None:
        await self._http.aclose()

    async def _do(self, call: Call[T], done: Finish = _calls.finish) -> T:
        timeout = httpx.USE_CLIENT_DEFAULT if call.timeout_s is None else call.timeout_s
        try:
            response = await self._http.request(
                call.method, call.path, json=call.json, timeout=timeout
            )
        except httpx.TransportError as exc:
            raise _calls.unreachable(call, self.url, exc) from exc
        result: T = done(call, response)
        return result

    async def health(self) -> Health:
        """Whether the console, its loop and the stage are well."""
        return await self._do(_calls.health())

    async def state(self) -> State:
        """The latest snapshot: setpoint, measured and true pose, actuators, on_target."""
        return await self._do(_calls.state())

    async def on_target(self) -> bool:
        """Whether the last move is on target (PI's ``ONT?``)."""
        return (await self.state()).on_target

    async def move(
        self,
        x_um: float,
        y_um: float,
        gamma_urad: float,
        wait: bool = True,
        timeout_s: float = 5.0,
        *,
        controller_record: bool = False,
    ) -> MoveResult:
        """Absolute move; with ``wait`` return once on target (``MoveTimeoutError`` if not).
        ``controller_record``: the controller records it too, at its servo rate (GCS
        stages; ``RefusedError`` on others), in ``move_trace(...)["controller"]``."""
        return await self._do(
            _calls.move(x_um, y_um, gamma_urad, wait, timeout_s, controller_record)
        )

    async def move_trace(self, move_id: int) -> dict[str, Any]:
        """A move's ticks from its command to on target plus 20 ms (``columns``), and the
        controller's own record when it asked for one (``controller``; ``complete``
        false while it is still read back: ask again)."""
        return await self._do(_calls.move_trace(move_id))

    async def jog(self, axis: Axis, step: float) -> MoveResult:
        """Relative move of the setpoint along ``axis``: µm for x and y, µrad for gamma."""
        return await self._do(_calls.jog(axis, step))

    async def check(self, x_um: float, y_um: float, gamma_urad: float) -> CheckResult:
        """Dry run (PI's ``VMO?``): reachable or not, and which PZT limits it."""
        return await self._do(_calls.check(x_um, y_um, gamma_urad))

    async def set_loop(self, mode: LoopMode) -> Ack:
        """Open (strain gauges only) or close (eddy-current probes) the end-effector loop."""
        return await self._do(_calls.set_loop(mode))

    async def halt(self) -> Ack:
        """Stop where the stage is; motion is refused until ``reset()`` (PI's ``STP``)."""
        return await self._do(_calls.halt())

    async def reset(self) -> Ack:
        """Clear a halt or fault; the setpoint becomes where the stage stands."""
        return await self._do(_calls.reset())

    async def start_run(
        self,
        n: int = 11,
        seed: int = 1,
        loop: str = "both",
        settle_timeout_s: float = 5.0,
        settle_s: float = 0.3,
    ) -> Run:
        """Start the Tables II/III protocol on ``n`` random points, each read ``settle_s``
        after the controller reports it on target; returns the run as it starts."""
        return await self.run(
            await self._do(_calls.start_run(n, seed, loop, settle_timeout_s, settle_s))
        )

    async def runs(self) -> list[RunSummary]:
        """Past and current runs, newest first."""
        return await self._do(_calls.runs())

    async def run(self, run_id: int) -> Run:
        """A run with its points so far and its mean errors beside the paper's."""
        return await self._do(_calls.run(run_id))

    async def run_csv(self, run_id: int) -> str:
        """The run's points as CSV text."""
        return await self._do(_calls.run_csv(run_id))

    async def cancel_run(self, run_id: int) -> Ack:
        """Stop a run after its current point."""
        return await self._do(_calls.cancel_run(run_id))

    async def wait_run(self, run_id: int, timeout_s: float = 600.0, poll_s: float = 0.25) -> Run:
        """Poll until the run is no longer running; ``RunTimeoutError`` past ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        run = await self.run(run_id)
        while run.running:
            if time.monotonic() > deadline:
                raise RunTimeoutError(f"run {run_id} still running after {timeout_s:g} s")
            await asyncio.sleep(poll_s)
            run = await self.run(run_id)
        return run

    def stream(self, open_timeout_s: float = 10.0) -> AsyncStateStream:
        """The ``/ws`` stream as an async iterator of ``State``; events gather in ``.events``."""
        return AsyncStateStream(ws_url(self.url), self._headers, open_timeout_s)

    # --- scans ---------------------------------------------------------------------

    async def verify_scan(self, request: ScanRequest) -> ScanVerification:
        """Check a path against the stage's limits, moving nothing: ok, the violations
        (limit, PZT or axis, where), the time scale that would fit, the worst element."""
        return await self._do(scan_calls.verify_scan(request), scan_calls.finish_scan)

    async def start_scan(self, request: ScanRequest) -> int:
        """Verify and start a scan; its id. ``ScanRefusedError`` (409) names what a path
        breaks; ``RefusedError`` when the stage is held, halted or faulted."""
        return await self._do(scan_calls.start_scan(request), scan_calls.finish_scan)

    async def scan(self, scan_id: int) -> Scan:
        """A scan: status, progress, summary and per-line tracking error (µm)."""
        return await self._do(scan_calls.scan(scan_id))

    async def scans(self) -> list[Scan]:
        """Past and current scans, newest first (without their lines)."""
        return await self._do(scan_calls.scans())

    async def stop_scan(self, scan_id: int) -> Ack:
        """End a scan where it is; the stage holds there."""
        return await self._do(scan_calls.stop_scan(scan_id))

    async def scan_csv(self, scan_id: int) -> str:
        """The scan's samples as CSV text (commanded, measured, true pose, targets)."""
        return await self._do(scan_calls.scan_csv(scan_id))

    async def scan_trace(self, scan_id: int) -> bytes:
        """The scan as HDF5 bytes (groups samples, segments, trace, controller)."""
        return await self._do(scan_calls.scan_trace(scan_id))

    async def wait_scan(self, scan_id: int, timeout_s: float = 600.0, poll_s: float = 0.25) -> Scan:
        """Poll until the scan has ended; ``RunTimeoutError`` past ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        scan = await self.scan(scan_id)
        while scan.running:
            if time.monotonic() > deadline:
                raise RunTimeoutError(f"scan {scan_id} still running after {timeout_s:g} s")
            await asyncio.sleep(poll_s)
            scan = await self.scan(scan_id)
        return scan

    async def run_scan(self, request: ScanRequest, timeout_s: float = 600.0) -> Scan:
        """Start a scan and wait for its end: the scan, with its lines."""
        return await self.wait_scan(await self.start_scan(request), timeout_s)
