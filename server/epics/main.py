"""The IOC process: settings from the environment, the link, caproto's server, until SIGTERM.

The supervisor passes the settings (``MICROSTAGE_EPICS_PREFIX``, ``..._EPICS_INTERFACES``,
``..._IPC_DIR``) in the environment. Channel Access has no authentication, so serving
beyond loopback is said loudly in the log; on loopback the beacons stay on loopback too
(caproto would otherwise send them to 255.255.255.255, every network this machine is on).
The ports are Channel Access's own settings (``EPICS_CA_SERVER_PORT``, ``EPICS_CAS_*``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Callable, MutableMapping
from typing import TYPE_CHECKING

from pydantic import ValidationError

from server.common.events import EventBus
from server.common.settings import Settings
from server.wire.link import StageLink

if TYPE_CHECKING:  # the IOC imports caproto, which main() checks for first
    from server.epics.ioc import StageIoc

log = logging.getLogger(__name__)

LOOPBACK_BEACONS = "127.255.255.255"
_FIRST_CONTACT_S = 30.0
_STOP_S = 2.0


def confine_beacons(settings: Settings, environ: MutableMapping[str, str]) -> None:
    """On loopback, send beacons to loopback only, whatever the environment says."""
    if settings.epics_loopback:
        environ["EPICS_CAS_AUTO_BEACON_ADDR_LIST"] = "NO"
        environ["EPICS_CAS_BEACON_ADDR_LIST"] = LOOPBACK_BEACONS


def announcement(settings: Settings) -> str:
    """The start-up line: the records, where they are served, and what that exposes."""
    p = settings.epics_prefix
    where = ", ".join(settings.epics_interfaces)
    line = f"EPICS IOC {p}: motor records {p}X, {p}Y, {p}GAMMA on Channel Access at {where}"
    if settings.epics_loopback:
        return line + " (loopback only)"
    return line + (
        ": Channel Access has no authentication, anyone reaching these addresses can move the stage"
    )


async def serve(
    settings: Settings, stop: asyncio.Event, started: Callable[[StageIoc], None] | None = None
) -> None:
    """Link to the stage process, build the records, serve them until ``stop`` is set.

    The IOC stops between two of its calls and only then lets the link go: a call cut in
    the middle would leave its connection to the stage process open.
    """
    from caproto.asyncio.server import Context

    from server.epics.ioc import StageIoc

    assert settings.ipc_dir is not None
    assert settings.epics_prefix is not None
    link = StageLink(settings.ipc_dir, EventBus(None))
    await link.start()
    try:
        if not await link.wait_ready(_FIRST_CONTACT_S):
            log.warning("no stage process yet (%s); serving, not connected", link.down_reason)
        ioc = StageIoc(settings.epics_prefix, link, settings.epics_hz)
        await ioc.start()
        context = Context(ioc.pvdb, list(settings.epics_interfaces))
        server = asyncio.create_task(context.run())
        follow = asyncio.create_task(ioc.run(stop))
        log.log(logging.INFO if settings.epics_loopback else logging.WARNING,
                "%s", announcement(settings))  # fmt: skip
        if started is not None:
            started(ioc)
        await asyncio.wait((server, follow), return_when=asyncio.FIRST_COMPLETED)
        stop.set()
        await follow
        server.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await server
        for circuit in list(context.circuits):  # caproto leaves clients' sockets open
            circuit.client.close()
    finally:
        try:  # bounded: the IOC exits even if the stage process stopped answering
            async with asyncio.timeout(_STOP_S):
                await link.stop()
        except TimeoutError:
            log.warning("the link to the stage process did not stop within %g s", _STOP_S)


def main() -> int:
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s epics[%(process)d] %(name)s: %(message)s",
    )
    logging.getLogger("caproto").setLevel(logging.WARNING)
    try:
        settings = Settings()
    except ValidationError as exc:
        print(f"epics process: invalid settings:\n{exc}", file=sys.stderr)
        return 2
    if settings.ipc_dir is None or settings.epics_prefix is None:
        print("epics process: MICROSTAGE_IPC_DIR and MICROSTAGE_EPICS_PREFIX must be set",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        import caproto  # noqa: F401
    except ImportError:
        print("epics process: caproto is missing; pip install 'microstage-console[epics]'",
              file=sys.stderr)  # fmt: skip
        return 2
    confine_beacons(settings, os.environ)
    return asyncio.run(_until_signal(settings))


async def _until_signal(settings: Settings) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await serve(settings, stop)
    log.info("IOC stopped")
    return 0
