"""``agvfmu plot``: the figure of a run, redrawn from any CSV the tools wrote."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import AgvfmuError
from .common import console, fail, output_file, require


def plot(
    csv: Path = typer.Argument(
        ..., help="A CSV agvfmu wrote: simulate's SCENARIO.csv or a gateway --log file."
    ),
    scenario: str | None = typer.Option(
        None,
        "--scenario",
        help="Scenario name in models/ or a .toml file: the gains, vehicle and wheel limit to show "
        "[default: vehicle and limit read from the rows, no gains].",
    ),
    out: Path | None = typer.Option(
        None, "--out", help="The PNG to write [default: the CSV's path with .png]."
    ),
) -> None:
    """Redraw the figure of a run from its CSV (simulate CSV or gateway --log CSV).

    A gateway log is drawn from its tracking rows, with its stops marked.
    """
    try:
        require("matplotlib", "drawing a figure")
        from ..sim.scenarios import load_scenario
        from ..tools.plotting import csv_kind, plot_csv, read_run_csv

        csv_kind(csv)  # a file that is not one of ours is refused before anything is written
        spec = None
        if scenario is not None:
            try:
                spec = load_scenario(scenario)
            except AgvfmuError as error:
                raise AgvfmuError(f"--scenario {scenario}: {error}") from None
        png = out if out is not None else csv.with_suffix(".png")
        if png.resolve() == csv.resolve():
            raise AgvfmuError(f"--out {png}: is the CSV itself")
        output_file(png, "--out")
        run = read_run_csv(csv)
        written = plot_csv(run, png, scenario=spec)
    except (AgvfmuError, OSError) as error:
        raise fail(str(error)) from None
    console.print(f"wrote {written}")
