"""The ``agvfmu`` command line: one Typer app, its commands registered here, explicitly.

Each command group lives in its own module and imports only downwards (the layers below the
command line); nothing registers itself by being imported.
"""

from __future__ import annotations

import typer

from . import fmu, mavlink, perf

__all__ = ["app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Backstepping trajectory tracking for differential-drive AGVs: FMUs and co-simulation.",
)
app.command("build")(fmu.build)
app.command("simulate")(fmu.simulate)
app.command("paper")(fmu.paper)
app.command("scenarios")(fmu.list_scenarios_command)
app.command("bench")(perf.bench)
app.command("tune")(perf.tune)
app.command("gateway")(mavlink.gateway)
app.command("simrover")(mavlink.simrover)


def main() -> None:
    """Entry point of the ``agvfmu`` script."""
    app()
