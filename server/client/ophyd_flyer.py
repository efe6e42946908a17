"""An ophyd-async flyable for a hardware-timed scan: the console follows the whole path by
itself (its loop streams it, or the controller's wave generator plays it), and bluesky
collects what it measured, one event per line and direction.

``prepare(request)`` verifies the path (``ScanRequest``; a path breaking a limit fails the
status with ``ScanRefusedError``, naming the limit, the PZT or axis and the time scale
that would fit); ``kickoff()`` starts it and is done once the console has accepted it;
``complete()`` is done when the scan has ended (failed unless it completed);
``collect()`` yields an event per line with its RMS and peak tracking error (µm), as the
probes saw it and, on the simulator, the truth (NaN on hardware). ``stop()`` ends it.

    flyer = MicrostageFlyer("http://127.0.0.1:8000", name="scan")
    RE(bps.prepare(flyer, ScanRequest(line_rate_hz=10.0), wait=True))
    RE(bp.fly([flyer], stream_name="lines", collect=True))

Needs the ``[bluesky]`` extra; it imports the client, not the console.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator
from typing import Any, Literal

import httpx
from event_model import DataKey, PartialEvent
from ophyd_async.core import AsyncStatus, Device, DeviceConnector

from server.client._calls import DEFAULT_URL
from server.client.aio import AsyncClient
from server.client.errors import ClientError, DisconnectedError
from server.client.scans import Scan, ScanRefusedError, ScanRequest

_POLL_S = 0.1
_COMPLETE_S = 900.0  # a scan longer than the console's 600 s record never completes
# Per line: (field, dtype, units); the errors are in-plane, √(e_x² + e_y²).
_FIELDS: tuple[tuple[str, Literal["integer", "number"], str], ...] = (
    ("line", "integer", ""),
    ("forward", "integer", ""),
    ("samples", "integer", ""),
    ("t_start_s", "number", "s"),
    ("rms_measured_um", "number", "um"),
    ("peak_measured_um", "number", "um"),
    ("rms_true_um", "number", "um"),
    ("peak_true_um", "number", "um"),
)


class _ClientConnector(DeviceConnector):
    """Opens the flyer's REST client in bluesky's event loop at ``connect()``."""

    def __init__(self, flyer: MicrostageFlyer) -> None:
        self._flyer = flyer

    async def connect_real(self, device: Device, timeout: float, force_reconnect: bool) -> None:
        await self._flyer.open(timeout)


class MicrostageFlyer(Device):
    """A scan on the console at ``url`` as a bluesky flyer (module docstring)."""

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        token: str | None = None,
        client_name: str = "ophyd-async flyer",
        name: str = "",
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self._url, self._token, self._client_name = url, token, client_name
        self._transport = transport
        self._client: AsyncClient | None = None
        self._request: ScanRequest | None = None
        self.scan_id: int | None = None
        self.scan: Scan | None = None  # the finished scan, once complete
        super().__init__(name=name, connector=_ClientConnector(self))

    @property
    def client(self) -> AsyncClient:
        if self._client is None:
            raise DisconnectedError(f"{self._url}: the flyer is not connected (await connect())")
        return self._client

    async def open(self, timeout_s: float) -> None:
        await self.close()
        self._client = AsyncClient(self._url, token=self._token, client_name=self._client_name,
                                   transport=self._transport)  # fmt: skip
        async with asyncio.timeout(timeout_s):
            await self._client.health()

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            await client.close()

    @AsyncStatus.wrap
    async def prepare(self, value: ScanRequest) -> None:
        """Verify the path; it is what ``kickoff`` starts."""
        checked = await self.client.verify_scan(value)
        if not checked.ok:
            words = "; ".join(v.message for v in checked.violations)
            raise ScanRefusedError(f"scan refused: {words}", checked)
        self._request, self.scan_id, self.scan = value, None, None

    @AsyncStatus.wrap
    async def kickoff(self) -> None:
        """Start the prepared scan; done once the console has it."""
        if self._request is None:
            raise RuntimeError(f"{self.name}: prepare(ScanRequest(...)) before kickoff()")
        self.scan_id, self.scan = await self.client.start_scan(self._request), None

    def complete(self) -> AsyncStatus[None]:
        """Done when the scan has ended; failed unless it completed."""
        return AsyncStatus(self._until_done())

    async def _until_done(self) -> None:
        if self.scan_id is None:
            raise RuntimeError(f"{self.name}: kickoff() before complete()")
        deadline = time.monotonic() + _COMPLETE_S
        scan = await self.client.scan(self.scan_id)
        while scan.running and time.monotonic() < deadline:
            await asyncio.sleep(_POLL_S)
            scan = await self.client.scan(self.scan_id)
        self.scan = scan
        if scan.status != "completed":
            raise ClientError(f"scan {scan.id} {scan.status}: {scan.message}")

    async def stop(self, success: bool = True) -> None:
        """End the scan where it is (the stage holds there)."""
        if self.scan_id is not None and (self.scan is None or self.scan.running):
            await self.client.stop_scan(self.scan_id)

    def describe_collect(self) -> dict[str, DataKey]:
        """One event per line and direction: its number, samples and tracking error."""
        source = f"{self._url}/api/scans"
        return {
            f"{self.name}-{key}": DataKey(source=source, dtype=dtype, shape=[], units=units)
            for key, dtype, units in _FIELDS
        }

    async def collect(self) -> AsyncIterator[PartialEvent]:
        """The lines of the finished scan, in the order they were scanned."""
        scan = self.scan
        if scan is None:
            return
        now = time.time()
        for line in scan.lines:
            values: dict[str, Any] = {
                "line": line.line,
                "forward": int(line.direction != "backward"),
                "samples": line.samples,
                "t_start_s": float(line.extra.get("t_start_s", math.nan)),
                "rms_measured_um": line.rms_measured_um,
                "peak_measured_um": line.peak_measured_um,
                "rms_true_um": math.nan if line.rms_true_um is None else line.rms_true_um,
                "peak_true_um": math.nan if line.peak_true_um is None else line.peak_true_um,
            }
            data = {f"{self.name}-{k}": v for k, v in values.items()}
            yield PartialEvent(data=data, timestamps=dict.fromkeys(data, now), time=now)


__all__ = ["MicrostageFlyer", "ScanRequest"]
