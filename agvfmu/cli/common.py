"""What every command shares: the consoles, the one way a command fails, interrupts, progress,
the checks of files and flags made before any work, and the optional extras.

Kept light on purpose: importing the command line (every ``agvfmu`` command, ``--version``
and ``-h`` included) imports this, typer and rich, and nothing numeric; each command imports
what it runs when it runs.
"""

from __future__ import annotations

import importlib.util
import math
import os
import re
import signal
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

import typer
from rich.console import Console
from rich.text import Text

from ..errors import AgvfmuError

__all__ = [
    "console",
    "errors",
    "fail",
    "usage",
    "seconds",
    "output_dir",
    "output_file",
    "fmu_file",
    "ssp_file",
    "archive_kind",
    "progress_bar",
    "stage",
    "Interrupted",
    "signals",
    "require",
    "MissingExtra",
    "flag_names",
    "check_connection",
]

# markup=False: text from users, files and libraries is printed as it is, brackets and all
console = Console(width=None if sys.stdout.isatty() else 140, markup=False, highlight=False)
errors = Console(stderr=True, markup=False, highlight=False)


def fail(message: str) -> typer.Exit:
    """Print ``error: MESSAGE`` (one line, literally) on stderr; the Exit to raise (status 1)."""
    line = " ".join(str(message).split())  # one line, whatever the message held
    errors.print(Text.assemble(("error:", "bold red"), " ", line), soft_wrap=True)
    return typer.Exit(code=1)


def usage(message: str) -> typer.Exit:
    """A usage error (flags that contradict each other): ``error: MESSAGE``, status 2, as click's own."""
    fail(message)
    return typer.Exit(code=2)


def seconds(value: float) -> str:
    return "never" if math.isinf(value) else f"{value:.2f} s"


# -- files and folders, checked before any work -------------------------------------------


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


FMU = "FMU"
SSP = "SSP"


def archive_kind(path: Path) -> str | None:
    """:data:`FMU` (a zip with modelDescription.xml), :data:`SSP` (with SystemStructure.ssd), or None.

    None for anything else: not a file, not a zip archive, or a zip that is neither.
    """
    if not path.is_file() or not zipfile.is_zipfile(path):
        return None
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
    except (OSError, zipfile.BadZipFile):
        return None
    if "modelDescription.xml" in names:
        return FMU
    return SSP if "SystemStructure.ssd" in names else None


def fmu_file(path: Path, flag: str) -> Path:
    """``path`` as an existing FMU or SSP archive (a zip file), checked up front."""
    if not path.exists():
        raise AgvfmuError(f"{flag} {path}: no such file")
    if path.is_dir():
        raise AgvfmuError(f"{flag} {path}: is a folder, not an FMU or SSP package")
    if not zipfile.is_zipfile(path):
        raise AgvfmuError(f"{flag} {path}: not an FMU or SSP package (not a zip archive)")
    return path


def ssp_file(path: Path, flag: str) -> Path:
    """``path`` as an SSP package (a zip with SystemStructure.ssd), checked up front."""
    fmu_file(path, flag)
    kind = archive_kind(path)
    if kind == FMU:
        raise AgvfmuError(f"{flag} {path}: an FMU, not an SSP package (it has no SystemStructure.ssd)")
    if kind != SSP:
        raise AgvfmuError(f"{flag} {path}: not an SSP package (a zip archive without SystemStructure.ssd)")
    return path


# -- progress -----------------------------------------------------------------------------


def stage(text: str) -> None:
    """A line saying what starts now (on a terminal and off it: logs and CI show each stage)."""
    console.print(f"{text} ...")


@contextmanager
def progress_bar(description: str, report_every: float = 15.0) -> Iterator[Callable[[float], None]]:
    """Progress of one long step; yields ``advance(fraction)``.

    On a terminal: a transient bar that appears once the work has run for a second. Elsewhere
    (a log, CI, a pipe): a line when the step starts and one every ``report_every`` seconds
    with the fraction done, so a long step is never silent.
    """
    started = time.monotonic()
    if not console.is_terminal:
        stage(description)
        last = [started]

        def report(fraction: float) -> None:
            now = time.monotonic()
            if now - last[0] >= report_every and fraction < 1.0:
                last[0] = now
                console.print(f"{description}: {100.0 * fraction:.0f} % ({now - started:.0f} s)")

        yield report
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
               TimeElapsedColumn(), TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=console, transient=True, auto_refresh=False) as bar:
        task = bar.add_task(description, total=1.0, visible=False)

        def advance(fraction: float) -> None:
            visible = time.monotonic() - started > 1.0
            bar.update(task, completed=fraction, visible=visible)
            if visible:
                bar.refresh()

        yield advance


# -- interrupts ---------------------------------------------------------------------------


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: the command stops, cleans up and exits 128 + the signal's number.

    A BaseException (as KeyboardInterrupt), so no ``except Exception`` swallows it; not a
    KeyboardInterrupt, so neither click nor a library mistakes it for its own.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def status(self) -> int:
        return 128 + self.signum


class _Signals:
    """SIGINT and SIGTERM for the whole command: one exception, raised where it is safe.

    Raised at once by default. Inside :meth:`deferred` (code that calls into FMUs, where an
    exception raised by the handler would land inside a slave's Python code and make the FMU
    fatal) it is only noted, and raised by :meth:`check`, which the master calls between FMU
    calls; a second signal there raises at once (the user insists).
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._deferring = 0

    def install(self) -> None:
        for number in (signal.SIGINT, signal.SIGTERM):
            signal.signal(number, self._handle)

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        first = self.received is None
        self.received = signum if first else self.received
        if not self._deferring or not first:
            raise Interrupted(signum)

    def check(self) -> None:
        """Raise :class:`Interrupted` if a signal arrived."""
        if self.received is not None:
            raise Interrupted(self.received)

    @contextmanager
    def deferred(self) -> Iterator[None]:
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
        self.check()

    @contextmanager
    def ignored_by_children(self) -> Iterator[None]:
        """Processes started inside ignore SIGINT (a terminal's Ctrl-C goes to the whole group).

        An ignored signal stays ignored in a child across exec (a handler does not: the child's
        Python would raise KeyboardInterrupt in it, with a traceback of its own), so a worker
        pool started here never sees a Ctrl-C; this process gets it again once they are
        started, and stops them. A Ctrl-C while they start (a few seconds) is not seen (the
        same signal disposition is the whole process's): pressed again, it stops the command.
        (Blocking the signal instead is not inherited: the child's start unblocks it.)
        """
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)
        self.check()


signals = _Signals()


# -- optional extras ----------------------------------------------------------------------

EXTRAS: Mapping[str, tuple[str, str]] = {
    "matplotlib": ("plot", "matplotlib"),
    "distributed": ("tune", "dask[distributed]"),
    "dask": ("tune", "dask[distributed]"),
    "ziglang": ("native", "ziglang"),
}
"""Module -> (the extra of agvfmu that brings it, the package)."""


class MissingExtra(AgvfmuError):
    """A command needs a package of one of agvfmu's extras that is not installed."""

    def __init__(self, what: str, module: str) -> None:
        extra, package = EXTRAS[module]
        self.extra = extra
        super().__init__(
            f"{what} needs {package}, which is not installed: pip install 'agvfmu[{extra}]' "
            "(or 'agvfmu[all]')"
        )


def require(module: str, what: str) -> None:
    """Raise :class:`MissingExtra` (naming the extra to install) when ``module`` is not installed."""
    if importlib.util.find_spec(module) is None:
        raise MissingExtra(what, module)


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


# -- messages in the user's words ---------------------------------------------------------


def flag_names(message: str, fields: Mapping[str, str]) -> str:
    """``message`` with the library's field names (``SimRoverOptions.max_message_rate``) as flags."""
    for field, flag in fields.items():
        message = re.sub(rf"\b{re.escape(field)}\b", flag, message)
    return message


_SCHEMES = ("tcp", "tcpin", "udpin", "udp", "udpout")


def check_connection(url: str, baud: int | None, flag: str = "--connect") -> None:
    """A connection string checked before anything is opened (the transport reads it later).

    Refuses a typo of a network scheme (``tpc:127.0.0.1:5760`` would otherwise be taken for a
    serial device of that name), an empty string, and ``--baud`` on a network link (where it
    means nothing). Whether a serial device opens is the transport's to say.
    """
    scheme, sep, rest = url.partition(":")
    network = bool(sep) and scheme in _SCHEMES
    if network:
        if baud is not None:
            raise AgvfmuError(f"--baud {baud}: applies to a serial link, not to {flag} {url}")
        return
    device = url.split(",", 1)[0]
    looks_like_network = bool(re.fullmatch(r"[A-Za-z][A-Za-z0-9+.-]*", scheme)) and bool(
        re.fullmatch(r"[^/:]*:\d+", rest)
    )
    if looks_like_network and not Path(device).exists():
        raise AgvfmuError(
            f"{flag} {url}: unknown connection type {scheme + ':'!r} (tcp:HOST:PORT, tcpin:, udpin:, "
            "udpout:, or a serial DEVICE[,BAUD] such as /dev/ttyACM0)"
        )
    if not device:
        raise AgvfmuError(f"{flag} {url!r}: empty connection string")
    if baud is not None and baud <= 0:
        raise AgvfmuError(f"--baud must be a positive number, got {baud}")
