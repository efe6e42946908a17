"""The paper's comparisons as pure functions: Figure 5, Table I, the workspace, Tables II/III.

Each module returns a frozen dataclass with a ``to_dict()`` giving a JSON-ready dict whose
keys carry their units; the CLI (``server.cli.experiments``) renders them.
"""
