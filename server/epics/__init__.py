"""The EPICS IOC process (``python -m server.epics``): the stage as Channel Access motor records.

``microstage serve --epics-prefix PREFIX:`` starts it beside the stage and web processes;
it is a client of the stage process over the same Unix sockets and table of operations as
the web process (``server.wire.link.StageLink``). caproto serves the records
(``docs/epics.md`` says why caproto). Loopback only unless ``--epics-interfaces`` names
other addresses: Channel Access has no authentication.
"""
