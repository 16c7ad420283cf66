"""What every command shares: the consoles and the one way a command fails."""

from __future__ import annotations

import math
import sys

import typer
from rich.console import Console

__all__ = ["console", "errors", "fail", "seconds"]

console = Console(width=None if sys.stdout.isatty() else 140)
errors = Console(stderr=True)


def fail(message: str) -> typer.Exit:
    """Print ``error: MESSAGE`` on stderr; the Exit to raise (status 1)."""
    errors.print(f"[bold red]error:[/] {message}", highlight=False)
    return typer.Exit(code=1)


def seconds(value: float) -> str:
    return "never" if math.isinf(value) else f"{value:.2f} s"
