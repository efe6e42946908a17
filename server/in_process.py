"""The console in one process: the stage side's service and the web app, joined by the
in-process link (``server.wire.local.LocalLink``) through the same table of operations the
Unix sockets carry.

Tests run it on a virtual clock (nothing moves unless a test or a wait steps the loop),
and ``microstage serve --single-process`` for debugging. This is the one module that joins
the two sides in one interpreter; the web process itself never imports the stage side.
"""

from __future__ import annotations

from fastapi import FastAPI

from server.common.settings import Settings
from server.stage_process.backends import Stage
from server.stage_process.endpoint import StageEndpoint
from server.stage_process.service import StageService
from server.web_process.app import create_app as create_web_app
from server.wire.local import LocalLink
from server.wire.serve import Dispatcher


def link_to(service: StageService) -> LocalLink:
    """A port to ``service``, starting and stopping it with the web app."""
    return LocalLink(
        Dispatcher(StageEndpoint(service)),
        service,
        bus=lambda: service.bus,
        halt=lambda source: service.console.halt(source),
        start=service.start,
        stop=service.stop,
        running=lambda: service.console.running,
        storage=service.storage,
    )


def create_app(settings: Settings | None = None, stage: Stage | None = None) -> FastAPI:
    """The whole console in this process, on ``settings`` (``stage``: a backend instance to
    use instead of the one ``settings.stage`` names, as a test's wrapper injecting faults).
    The stage service is ``app.state.stage_service``."""
    settings = settings if settings is not None else Settings()
    service = StageService(settings, stage)
    app = create_web_app(settings.model_copy(update={"ipc_dir": None}), link_to(service))
    app.state.stage_service = service
    return app
