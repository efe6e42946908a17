"""The web process: FastAPI, uvicorn, the 3D view and the page, linked to the stage process.

Run as ``python -m server.web_process`` by ``microstage serve``'s supervisor, with its
settings in the environment (``MICROSTAGE_IPC_DIR`` names the stage process's sockets).
"""

from __future__ import annotations

import logging
import sys

from server.common.settings import Settings
from server.web_process.http_server import console_server


def main() -> int:
    settings = Settings()
    if settings.ipc_dir is None:
        print("web process: MICROSTAGE_IPC_DIR is not set", file=sys.stderr)
        return 2
    from server.web_process.app import create_app

    app = create_app(settings)
    console_server(app, settings.host, settings.port, freeze_gc=True).run()
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    sys.exit(main())
