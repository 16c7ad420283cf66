"""``agvfmu cross-check OUT``: the native FMUs as FMI Cross-Check test FMUs (agvfmu.sim.crosscheck)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import typer

from ..errors import AgvfmuError
from .common import console, fail, output_dir

__all__ = ["cross_check"]


def cross_check(
    out: Path = typer.Argument(
        ..., help="The repository folder: fmus/<FMI version>/cs/<platform>/... under it."
    ),
    fmu_dir: Path = typer.Option(
        None, "--fmu-dir", help="Take the six native FMUs from here [default: build them for every platform]."
    ),
) -> None:
    """Write the native FMUs in the layout of the fmi-cross-check repository, with their
    inputs, reference results, options, ReadMe and licence."""
    from ..sim.crosscheck import write_cross_check

    try:
        folder = output_dir(out, "OUT")
        if fmu_dir is not None:
            written = write_cross_check(folder, fmu_dir)
        else:
            from ..fmi.native.build import build_native

            with tempfile.TemporaryDirectory(prefix="agvfmu_crosscheck_") as tmp:
                console.print("building the native FMUs for every platform")
                build_native(Path(tmp), progress=console.print)
                written = write_cross_check(folder, Path(tmp))
    except (AgvfmuError, OSError, ValueError) as error:
        raise fail(str(error)) from None
    for model in written:
        console.print(f"wrote {model.folder}")
    console.print(
        f"{len(written)} test FMUs (FMI 2.0 and 3.0, each platform they carry) in {folder / 'fmus'}"
    )
