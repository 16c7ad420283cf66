"""What every command shares: the consoles and the one way a command fails."""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer
from rich.console import Console
from rich.text import Text

from ..errors import AgvfmuError

__all__ = ["console", "errors", "fail", "seconds", "output_dir", "output_file", "fmu_file", "progress_bar"]

# markup=False: text from users, files and libraries is printed as it is, brackets and all
console = Console(width=None if sys.stdout.isatty() else 140, markup=False, highlight=False)
errors = Console(stderr=True, markup=False, highlight=False)


def fail(message: str) -> typer.Exit:
    """Print ``error: MESSAGE`` (one line, literally) on stderr; the Exit to raise (status 1)."""
    line = " ".join(str(message).split())  # one line, whatever the message held
    errors.print(Text.assemble(("error:", "bold red"), " ", line), soft_wrap=True)
    return typer.Exit(code=1)


def seconds(value: float) -> str:
    return "never" if math.isinf(value) else f"{value:.2f} s"


def output_dir(path: Path, flag: str) -> Path:
    """``path`` as a folder the command can write into, checked before any work is done.

    Raises AgvfmuError naming ``flag`` when it is a file, lies under a file, cannot be made or
    is not writable (a read-only file system included: a probe file is written and removed).
    """
    if path.exists() and not path.is_dir():
        raise AgvfmuError(f"{flag} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".agvfmu-probe-"):
            pass
    except OSError as error:
        raise AgvfmuError(f"{flag} {path}: cannot write there ({error.strerror or error})") from None
    return path


def output_file(path: Path, flag: str) -> Path:
    """``path`` as a file the command can write, checked up front (its folder is made)."""
    if path.is_dir():
        raise AgvfmuError(f"{flag} {path}: is a folder, not a file")
    try:
        output_dir(path.parent if str(path.parent) else Path("."), flag)
    except AgvfmuError as error:
        raise AgvfmuError(f"{flag} {path}: its folder {str(error).split(' ', 1)[1]}") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise AgvfmuError(f"{flag} {path}: exists and is not writable")
    return path


def fmu_file(path: Path, flag: str) -> Path:
    """``path`` as an existing FMU or SSP archive (a zip file), checked up front."""
    if not path.is_file():
        raise AgvfmuError(f"{flag} {path}: no such file")
    if not zipfile.is_zipfile(path):
        raise AgvfmuError(f"{flag} {path}: not an FMU or SSP package (not a zip archive)")
    return path


@contextmanager
def progress_bar(description: str) -> Iterator[Callable[[float], None]]:
    """A transient progress bar on a terminal (nothing otherwise); yields ``advance(fraction)``.

    It appears only once the work has run for a second, so quick commands stay quiet.
    """
    if not console.is_terminal:
        yield lambda fraction: None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
               TimeElapsedColumn(), TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=console, transient=True, auto_refresh=False) as bar:
        task = bar.add_task(description, total=1.0, visible=False)
        started = time.monotonic()

        def advance(fraction: float) -> None:
            visible = time.monotonic() - started > 1.0
            bar.update(task, completed=fraction, visible=visible)
            if visible:
                bar.refresh()

        yield advance
