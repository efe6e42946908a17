"""One module per experiment; list it here to make it a ``microstage experiment`` command."""

EXPERIMENT_MODULES: tuple[str, ...] = (
    "server.cli.experiments.workspace",
    "server.cli.experiments.table1",
    "server.cli.experiments.sweep",
    "server.cli.experiments.random_points",
    "server.cli.experiments.calibrate",
    "server.cli.experiments.ablation",
    "server.cli.experiments.step",
    "server.cli.experiments.bode",
)
