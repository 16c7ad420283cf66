"""``agvfmu info`` and ``agvfmu validate``: an FMU or SSP package looked at as fmpy's commands do."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import AgvfmuError
from .common import FMU, archive_kind, console, fail, fmu_file


def info(
    path: Path = typer.Argument(..., metavar="FMU|SSP", help="An FMU or an SSP package."),
) -> None:
    """Describe an FMU (variables, units, defaults, platforms, its documentation) or an SSP package."""
    from ..tools.inspect_fmu import describe

    try:
        fmu_file(path, "FMU|SSP")
        lines = describe(path)
    except (AgvfmuError, OSError) as error:
        raise fail(str(error)) from None
    for line in lines:
        console.print(line, soft_wrap=True)


def validate(
    path: Path = typer.Argument(..., metavar="FMU", help="An FMU (.fmu)."),
) -> None:
    """Validate an FMU: fmpy's validation, then the project's checks (platforms, GUID, zip entries).

    Exits with status 1 when there is a problem (each printed on its own line), 0 when none.
    """
    from ..tools.inspect_fmu import check

    try:
        fmu_file(path, "FMU")
        if archive_kind(path) != FMU:
            raise AgvfmuError(f"{path}: not an FMU (no modelDescription.xml in it)")
        problems, notes = check(path)
    except (AgvfmuError, OSError) as error:
        raise fail(str(error)) from None
    for note in notes:
        console.print(f"  {note}", soft_wrap=True)
    if problems:
        for problem in problems:
            console.print(f"problem: {problem}", soft_wrap=True)
        raise fail(f"{path}: {len(problems)} problem(s) found")
    console.print(f"{path}: no problems found")
