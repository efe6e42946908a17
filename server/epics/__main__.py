"""``python -m server.epics``: the IOC process, as the supervisor starts it."""

from server.epics.main import main

raise SystemExit(main())
