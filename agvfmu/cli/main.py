"""The ``agvfmu`` command line: one Typer app, its commands registered here, explicitly.

Each command group lives in its own module and imports only downwards (the layers below the
command line); nothing registers itself by being imported.
"""

from __future__ import annotations

import typer

from .._version import __version__
from . import crosscheck, fmu, identify, mavlink, perf, plot, simrover

__all__ = ["app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,  # help text is printed as written: "[default: ...]" stays
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Backstepping trajectory tracking for differential-drive AGVs: FMUs and co-simulation.",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agvfmu {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Backstepping trajectory tracking for differential-drive AGVs: FMUs and co-simulation."""


app.command("build")(fmu.build)
app.command("simulate")(fmu.simulate)
app.command("paper")(fmu.paper)
app.command("scenarios")(fmu.list_scenarios_command)
app.command("bench")(perf.bench)
app.command("tune")(perf.tune)
app.command("gateway")(mavlink.gateway)
app.command("simrover")(simrover.simrover)
app.command("identify")(identify.identify)
app.command("plot")(plot.plot)
app.command("cross-check")(crosscheck.cross_check)
app.add_typer(__import__(f"{__package__}.onboard", fromlist=["app"]).app, name="onboard")  # lazy inside


def main() -> None:
    """Entry point of the ``agvfmu`` script."""
    app()
