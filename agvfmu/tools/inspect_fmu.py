"""An FMU or SSP package as an fmpy user looks at one: what it is, whether it is sound, a run alone.

- :func:`describe`: what ``agvfmu info`` prints (as ``fmpy info``, with every variable's
  causality, variability, type, start value and unit, the platforms, the default experiment and
  what the FMU's own documentation says; for an SSP package its components, connections and
  parameter sets).
- :func:`check`: what ``agvfmu validate`` reports: fmpy's validation of the model description,
  then the project's own checks of the archive, which fmpy does not make: the platforms (every
  ``binaries/`` folder a platform of the FMU's FMI version, holding the model identifier's
  library), the pairing of GUID and binaries (a binary that carries a GUID carries this one; on
  this machine's platform the FMU instantiates with its GUID and initializes), and the zip
  entries (relative paths, no duplicates, stored or deflated, readable file modes).
- :func:`simulate_alone`: an FMU run alone through :func:`fmpy.simulate_fmu`, as ``fmpy
  simulate`` runs it, its outputs written to a CSV.
"""

from __future__ import annotations

import html.parser
import re
import stat
import textwrap
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..errors import AgvfmuError

__all__ = ["describe", "check", "simulate_alone", "FMI2_PLATFORMS", "FMI3_PLATFORMS"]

FMI2_PLATFORMS = ("linux32", "linux64", "win32", "win64", "darwin32", "darwin64")
"""The platform folders FMI 2.0 names (section 2.1, "binaries")."""
FMI3_PLATFORMS = tuple(
    f"{arch}-{system}"
    for arch in ("aarch32", "aarch64", "riscv32", "riscv64", "x86", "x86_64", "ppc32", "ppc64")
    for system in ("darwin", "linux", "windows")
)
"""The ``<arch>-<sys>`` platform tuples FMI 3.0 names (section 2.5.1.1)."""
_SUFFIX = {"linux": ".so", "win": ".dll", "windows": ".dll", "darwin": ".dylib"}
_GUID = re.compile(rb"\{?[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}\}?")


def _model_description(path: Path) -> Any:
    from fmpy import read_model_description

    try:
        return read_model_description(str(path))
    except (zipfile.BadZipFile, OSError, KeyError) as error:
        raise AgvfmuError(f"{path}: not an FMU ({error})") from None
    except Exception as error:  # fmpy raises bare Exceptions for an invalid model description
        raise AgvfmuError(f"{path}: not a valid FMU: {' '.join(str(error).split())}") from None


def _host_platform(version: str) -> str:
    """This machine's platform as the FMU's version names it."""
    from fmpy import platform, platform_tuple

    return str(platform_tuple if version.startswith("3") else platform)


def _platforms(path: Path) -> list[str]:
    """The ``binaries/`` folders of an FMU, and "C sources" when it carries ``sources/``."""
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
    folders = sorted(
        {
            n.split("/")[1]
            for n in names
            if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[1]
        }
    )
    return folders + (["C sources"] if any(n.startswith("sources/") for n in names) else [])


# -- info -----------------------------------------------------------------------------------


class _Text(html.parser.HTMLParser):
    """The text of an HTML page: headings and paragraphs as lines, scripts and styles left out."""

    _BLOCKS = {"p", "h1", "h2", "h3", "h4", "li", "tr", "pre", "div", "br", "table", "title"}

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []
        self._current: list[str] = []
        self._skip = 0

    def handle_starttag(self, tag: str, attrs: Any) -> None:
        if tag in ("script", "style"):
            self._skip += 1
        elif tag in self._BLOCKS:
            self._flush()

    def handle_endtag(self, tag: str) -> None:
        if tag in ("script", "style"):
            self._skip = max(0, self._skip - 1)
        elif tag in self._BLOCKS:
            self._flush()

    def handle_data(self, data: str) -> None:
        if not self._skip:
            self._current.append(data)

    def _flush(self) -> None:
        line = " ".join("".join(self._current).split())
        if line and (not self.lines or self.lines[-1] != line):  # a page's title is often its heading
            self.lines.append(line)
        self._current = []

    def text(self) -> list[str]:
        self._flush()
        return self.lines


def documentation_text(path: Path, width: int = 100, limit: int = 40) -> list[str]:
    """What ``documentation/index.html`` of an FMU says, as wrapped lines (at most ``limit``)."""
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        page = next((n for n in ("documentation/index.html", "documentation/_main.html") if n in names), None)
        if page is None:
            return []
        parser = _Text()
        parser.feed(archive.read(page).decode("utf-8", errors="replace"))
    lines = [wrapped for line in parser.text() for wrapped in textwrap.wrap(line, width) or [""]]
    if len(lines) > limit:
        lines = lines[:limit] + [f"... ({len(lines) - limit} more lines in {page})"]
    return [f"({page})"] + lines


def _start(variable: Any) -> str:
    return "" if variable.start is None else str(variable.start)


def _unit(variable: Any) -> str:
    unit = variable.unit or (variable.declaredType.unit if variable.declaredType is not None else None)
    return unit or ""


def _table(rows: list[tuple[str, ...]], indent: str = "  ") -> list[str]:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return [
        (indent + "  ".join(cell.ljust(widths[i]) for i, cell in enumerate(row))).rstrip() for row in rows
    ]


def describe_fmu(path: Path) -> list[str]:
    """The lines ``agvfmu info FMU`` prints."""
    md = _model_description(path)
    kinds = [k for k, v in (("co-simulation", md.coSimulation), ("model exchange", md.modelExchange)) if v]
    identifier = (md.coSimulation or md.modelExchange).modelIdentifier if kinds else ""
    experiment = md.defaultExperiment
    lines = [f"{path}", ""]
    lines += _table([
        ("Model name", md.modelName or ""),
        ("Model identifier", identifier),
        ("Description", md.description or ""),
        ("FMI version", md.fmiVersion),
        ("FMI type", ", ".join(kinds) or "none"),
        ("GUID" if md.fmiVersion.startswith("2") else "Instantiation token", md.guid or ""),
        ("Platforms", ", ".join(_platforms(path)) or "none"),
        ("Generation tool", md.generationTool or ""),
        ("Author", md.author or ""),
        ("License", md.license or ""),
        ("Version", md.version or ""),
        ("Variables", str(len(md.modelVariables))),
    ])  # fmt: skip
    if experiment is not None:
        lines += ["", "Default experiment", ""]
        lines += _table([
            ("Start time", str(experiment.startTime or "")),
            ("Stop time", str(experiment.stopTime or "")),
            ("Step size", str(experiment.stepSize or "")),
        ])  # fmt: skip
    lines += ["", "Variables", ""]
    rows = [("name", "causality", "variability", "type", "start", "unit", "description")]
    rows += [
        (v.name, v.causality or "", v.variability or "", v.type, _start(v), _unit(v), v.description or "")
        for v in md.modelVariables
    ]
    lines += _table(rows)
    documentation = documentation_text(path)
    if documentation:
        lines += ["", "Documentation " + documentation[0], ""] + [f"  {line}" for line in documentation[1:]]
    return lines


def describe_ssp(path: Path) -> list[str]:
    """The lines ``agvfmu info SSP`` prints: components, connections, parameter sets, experiment."""
    from fmpy.ssp.ssd import read_ssd

    try:
        ssd = read_ssd(str(path))
    except Exception as error:  # fmpy raises bare Exceptions for an invalid SSD
        raise AgvfmuError(f"{path}: not a valid SSP package: {' '.join(str(error).split())}") from None
    with zipfile.ZipFile(path) as archive:
        sets = sorted(n for n in archive.namelist() if n.endswith(".ssv"))
    system = ssd.system
    lines = [f"{path}", ""]
    lines += _table([
        ("System", f"{system.name}" + (f": {system.description}" if system.description else "")),
        ("SSP version", str(ssd.version)),
        ("Components", str(len(system.elements))),
        ("Connections", str(len(system.connections))),
        ("Parameter sets", ", ".join(sets) or "none"),
        ("Bound", ", ".join(b.source or "(inline)" for b in system.parameterBindings) or "none"),
    ])  # fmt: skip
    if ssd.defaultExperiment is not None:
        lines += _table([("Stop time", str(ssd.defaultExperiment.stopTime))])
    lines += ["", "Components", ""]
    lines += _table([("name", "source", "connectors")] + [
        (c.name, c.source or "", str(len(c.connectors))) for c in system.elements
    ])  # fmt: skip
    lines += ["", "Connections", ""]
    lines += _table([("from", "to")] + [
        (f"{c.startElement}.{c.startConnector}", f"{c.endElement}.{c.endConnector}")
        for c in system.connections
    ])  # fmt: skip
    return lines


def describe(path: Path) -> list[str]:
    """``agvfmu info``: an FMU's or an SSP package's description, as lines."""
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
    if "modelDescription.xml" in names:
        return describe_fmu(path)
    if "SystemStructure.ssd" in names:
        return describe_ssp(path)
    raise AgvfmuError(f"{path}: neither an FMU (no modelDescription.xml) nor an SSP package")


# -- validate ---------------------------------------------------------------------------------


def _zip_problems(archive: zipfile.ZipFile) -> list[str]:
    problems = []
    seen: set[str] = set()
    for info in archive.infolist():
        name = info.filename
        if name in seen:
            problems.append(f"{name}: in the archive twice")
        seen.add(name)
        parts = name.split("/")
        if name.startswith("/") or "\\" in name or ".." in parts or re.match(r"^[A-Za-z]:", name):
            problems.append(f"{name}: not a relative path with '/' (absolute, '..' or '\\\\' in it)")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            method = info.compress_type
            problems.append(f"{name}: compressed with method {method} (FMI allows stored or deflate)")
        mode = info.external_attr >> 16
        if info.create_system == 3 and mode:  # Unix modes recorded: an unzip restores them
            folder = name.endswith("/") or stat.S_ISDIR(mode)
            needed = 0o555 if folder else 0o444
            if mode & needed != needed or mode & 0o022:
                kind, usual = ("folder", 0o755) if folder else ("file", 0o644)
                problems.append(
                    f"{name}: {kind} mode {stat.S_IMODE(mode):04o} (a {kind} everyone can read"
                    f"{' and enter' if folder else ''} and only its owner write: {usual:04o})"
                )
    return problems


def _platform_problems(archive: zipfile.ZipFile, md: Any) -> tuple[list[str], list[str]]:
    version = md.fmiVersion
    known = FMI3_PLATFORMS if version.startswith("3") else FMI2_PLATFORMS
    identifiers = {i.modelIdentifier for i in (md.coSimulation, md.modelExchange) if i is not None}
    folders: dict[str, set[str]] = {}
    for name in archive.namelist():
        parts = name.split("/")
        if parts[0] == "binaries" and len(parts) > 2 and parts[2]:
            folders.setdefault(parts[1], set()).add("/".join(parts[2:]))
    problems, notes = [], []
    for folder, files in sorted(folders.items()):
        if folder not in known:
            three = version.startswith("3")
            other, other_version = (FMI2_PLATFORMS, "2.0") if three else (FMI3_PLATFORMS, "3.0")
            said = f"a platform of FMI {other_version}" if folder in other else "no platform FMI names"
            problems.append(f"binaries/{folder}: {said}, not one of FMI {version}")
            continue
        system = folder.split("-")[-1] if version.startswith("3") else re.sub(r"\d+$", "", folder)
        for identifier in sorted(identifiers):
            library = identifier + _SUFFIX[system]
            if library not in files:
                problems.append(f"binaries/{folder}: has no {library} (the model identifier's library)")
    if not folders and not any(n.startswith("sources/") for n in archive.namelist()):
        problems.append("no binaries/ and no sources/: nothing a tool can run")
    notes.append(f"platforms: {', '.join(sorted(folders)) or 'none'}")
    return problems, notes


def _guid_problems(archive: zipfile.ZipFile, md: Any) -> tuple[list[str], list[str]]:
    token = (md.guid or md.instantiationToken or "").encode()
    bare = token.strip(b"{}").lower()
    problems, paired, silent = [], [], []
    for name in sorted(n for n in archive.namelist() if n.startswith("binaries/") and not n.endswith("/")):
        found = {m.strip(b"{}").lower() for m in _GUID.findall(archive.read(name))}
        if not found:
            silent.append(name)
        elif bare in found:
            paired.append(name)
        else:
            carried = ", ".join(sorted(f.decode() for f in found))
            problems.append(
                f"{name}: carries GUID {carried}, not the model description's {token.decode()} "
                "(built from another model description: a tool's instantiation is refused)"
            )
    notes = []
    if paired:
        where = ", ".join(Path(p).parent.name for p in paired)
        notes.append(
            f"GUID: carried by {len(paired)} {'binary' if len(paired) == 1 else 'binaries'} ({where})"
        )
    if silent:
        notes.append(
            f"GUID: not in {len(silent)} of the binaries (they do not check it: {', '.join(silent)})"
        )
    return problems, notes


def _instantiates(path: Path, md: Any) -> tuple[list[str], list[str]]:
    """On this machine's platform: instantiated with its own GUID and initialized with its defaults."""
    from ..fmi.instance import FMUInstance

    host = _host_platform(md.fmiVersion)
    if host not in _platforms(path):
        return [], [f"not instantiated: no binary for this machine's platform {host}"]
    if md.coSimulation is None:
        return [], ["not instantiated: not a co-simulation FMU"]
    try:
        with FMUInstance(path) as instance:
            instance.setup({})
    except AgvfmuError as error:
        said = " ".join(str(error).split())
        return [f"{host}: does not instantiate and initialize with its own GUID: {said}"], []
    return [], [f"{host}: instantiates with its GUID and initializes with its defaults"]


def check(path: Path) -> tuple[list[str], list[str]]:
    """``agvfmu validate``: (problems, notes) of an FMU; no problems means it passed every check."""
    from fmpy.validation import validate_fmu

    md = _model_description(path)
    problems = [f"fmpy: {' '.join(str(p).split())}" for p in validate_fmu(str(path))]
    notes = [f"fmpy validation: {len(problems)} problem(s)"]
    with zipfile.ZipFile(path) as archive:
        zip_problems = _zip_problems(archive)
        platform_problems, platform_notes = _platform_problems(archive, md)
        guid_problems, guid_notes = _guid_problems(archive, md)
    problems += zip_problems + platform_problems + guid_problems
    notes += [f"zip entries: {len(zip_problems)} problem(s)"] + platform_notes + guid_notes
    if not problems:
        more, said = _instantiates(path, md)
        problems += more
        notes += said
    return problems, notes


# -- run one FMU alone ------------------------------------------------------------------------


def _start_value(variable: Any, text: str) -> Any:
    kind = variable.type
    try:
        if kind in ("Real", "Float64", "Float32"):
            return float(text)
        if kind in ("Integer", "Enumeration") or kind.startswith(("Int", "UInt")):
            number = float(text)
            if not number.is_integer():
                raise ValueError
            return int(number)
    except ValueError:
        raise AgvfmuError(f"--start-values {variable.name} {text}: not a {kind} value") from None
    if kind == "Boolean":
        if text.lower() not in ("true", "false", "1", "0"):
            raise AgvfmuError(f"--start-values {variable.name} {text}: must be true or false")
        return text.lower() in ("true", "1")
    return text


def _number(text: Any) -> float | None:
    """A default experiment's attribute (fmpy keeps them as given, text) as a number, or None."""
    try:
        return float(text) if text not in (None, "") else None
    except (TypeError, ValueError):
        return None


def simulate_alone(
    path: Path,
    start_values: Mapping[str, str],
    step: float | None,
    stop: float | None,
    csv_path: Path,
    between_steps: Callable[[], None] = lambda: None,
) -> tuple[int, list[str]]:
    """Run an FMU alone with :func:`fmpy.simulate_fmu`; write its outputs to ``csv_path``.

    ``step`` and ``stop`` default to the FMU's default experiment (fmpy's defaults where it
    has none); start values are typed by their variables and an unknown name is refused with
    the names there are. ``between_steps`` is called between communication steps (it may raise
    to stop the run). The CSV is written whole or not at all. Returns (rows, columns).
    """
    from fmpy import simulate_fmu
    from fmpy.util import write_csv

    md = _model_description(path)
    variables = {v.name: v for v in md.modelVariables}
    typed = {}
    for name, text in start_values.items():
        variable = variables.get(name)
        settable_here = variable is not None and (
            variable.causality in ("parameter", "input") or variable.initial == "exact"
        )
        if not settable_here:
            settable = sorted(v.name for v in md.modelVariables if v.causality in ("parameter", "input"))
            why = "no such variable" if variable is None else f"a {variable.causality}, not settable"
            raise AgvfmuError(f"--start-values {name}: {why} in {path} (settable: {', '.join(settable)})")
        typed[name] = _start_value(variable, text)
    experiment = md.defaultExperiment
    stop_time = stop if stop is not None else _number(experiment.stopTime if experiment else None)
    step_size = step if step is not None else _number(experiment.stepSize if experiment else None)
    messages: list[str] = []

    def logger(_env: Any, _instance: Any, status: int, _category: Any, message: bytes) -> None:
        messages.append(message.decode(errors="replace") if isinstance(message, bytes) else str(message))

    def step_finished(_time: float, _recorder: Any) -> bool:
        between_steps()
        return True

    try:
        result = simulate_fmu(
            str(path), stop_time=stop_time, output_interval=step_size, step_size=step_size,
            start_values=typed, logger=logger, step_finished=step_finished,
            fmi_type="CoSimulation" if md.coSimulation is not None else "ModelExchange",
        )  # fmt: skip
    except AgvfmuError:
        raise
    except Exception as error:  # fmpy raises bare Exceptions for a failed FMI call or a bad FMU
        said = f"; the FMU's log: {' | '.join(messages[-3:])}" if messages else ""
        raise AgvfmuError(f"{path}: the run failed: {' '.join(str(error).split())}{said}") from None
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    part = csv_path.with_name(csv_path.name + ".part")
    try:
        write_csv(str(part), result)
        part.replace(csv_path)
    finally:
        part.unlink(missing_ok=True)
    return len(result), [n for n in result.dtype.names if n != "time"]
