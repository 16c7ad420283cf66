"""Build the three FMUs from ``fmu_src/`` with pythonfmu, and make their descriptions clean.

pythonfmu writes a modelDescription.xml without units, declared types, bounds, dependencies or
InitialUnknowns. The build rewrites it from the FMU's interface declaration
(:mod:`agvfmu.fmi.interface`), after checking that the slave registered exactly those
variables in that order, and renders each FMU's ``documentation/index.html`` from the same
declaration (:mod:`agvfmu.fmi.docs`).

Each FMU carries :mod:`agvfmu.core`, :mod:`agvfmu.fmi.interface`, :mod:`agvfmu.fmi.slave` and
the part of pythonfmu's Python package that runs in the FMU (not its build tooling) in its
resources, so it runs where agvfmu is not installed. It needs Python (with the standard
library only: no numpy) and pythonfmu's binary, which is inside the FMU, behind agvfmu's status
guard (``guard.c``) on linux64 and win64, both cross-compiled by :mod:`agvfmu.fmi.toolchain`.

The FMU is reproducible and holds nothing of the build machine: the same inputs give the same
bytes (fixed time stamps, :mod:`agvfmu.fmi.archive`), the GUID is derived from the interface
(it changes only when the variables, their structure or the capabilities do), and no path of
the build machine (libpython, the checkout, the virtual environment) is in any file.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
import uuid
import zipfile
from collections.abc import Callable
from pathlib import Path
from xml.etree import ElementTree as ET

from .._version import __version__
from ..errors import BuildError
from ..paths import fmu_source_dir
from .archive import entries_of, write_archive
from .docs import USER_GUIDE, number_text, render_documentation, start_text
from .interface import DECLARED_TYPES, INTERFACES, UNITS, FmuInterface, VariableSpec
from .toolchain import PLATFORMS, cold_note, compile_for, is_cold

__all__ = [
    "FMU_SCRIPTS",
    "LOG_CATEGORIES",
    "icon_of",
    "build_fmus",
    "build_fmu",
    "rewrite_model_description",
    "compile_c",
    "compile_guard",
    "libpython_path",
    "libpython_name",
    "interface_guid",
    "PYTHONFMU_BUILD_TOOLING",
]

FMU_SCRIPTS: dict[str, str] = {
    "AGVTracker": "agv_tracker.py",
    "AGVPlant": "agv_plant.py",
    "AGVReference": "agv_reference.py",
}
"""Model identifier -> slave script in ``fmu_src/``."""

LOG_CATEGORIES: tuple[tuple[str, str], ...] = (
    ("logStatusWarning", "Log messages with fmi2Warning / fmi3Warning status."),
    ("logStatusDiscard", "Log messages with Discard status: a step refused for its inputs (named)."),
    ("logStatusError", "Log messages with Error status: an invalid parameter, a refused call (named)."),
    ("logStatusFatal", "Log messages with Fatal status: the instance can no longer be used."),
    ("logAll", "Every log message, also those with OK status."),
)
"""The log categories of every agvfmu FMU, with what each holds (the FMUs log under these names)."""

_ICONS = Path(__file__).resolve().parent / "icons"


def icon_of(model_identifier: str) -> bytes:
    """The FMU's icon (PNG, 128 x 128): FMI 2.0 ``model.png``, FMI 3.0 ``terminalsAndIcons/icon.png``.

    The native twins share their pythonfmu model's icon; the files are in ``agvfmu/fmi/icons/``.
    """
    short = model_identifier.removeprefix("AGV").removesuffix("Native").lower()
    return (_ICONS / f"{short}.png").read_bytes()


_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
_GUARD_SOURCE = Path(__file__).resolve().parent / "guard.c"
_CARRIED = ("__init__.py", "_version.py", "core", "fmi/__init__.py", "fmi/interface.py", "fmi/slave.py")

PYTHONFMU_BUILD_TOOLING = ("builder.py", "deploy.py", "csvbuilder.py", "osutil.py", "__main__.py")
"""pythonfmu's modules that only build or deploy FMUs: left out of the FMU's resources.

The slave runs ``fmi2slave`` with ``variables``, ``enums``, ``logmsg``, ``default_experiment``
and ``_version``; ``osutil`` is used only by the builder, ``__main__`` is the command line.
"""

_PYTHONFMU_INIT = b'''"""pythonfmu's runtime, as an agvfmu FMU carries it (its build tooling is left out)."""

from ._version import __version__
from .default_experiment import DefaultExperiment
from .enums import Fmi2Causality, Fmi2Initial, Fmi2Variability
from .fmi2slave import Fmi2Slave
from .variables import Boolean, Integer, Real, String
'''
"""The FMU's ``resources/pythonfmu/__init__.py``: pythonfmu's own without ``from .builder import``."""

_GUARDED = {"linux64": ".so", "win64": ".dll"}
"""pythonfmu's platforms and their suffix: each gets the guard in front of pythonfmu's binary."""


def built_elsewhere(path: Path, interface: FmuInterface) -> str | None:
    """Why the pythonfmu FMU at ``path`` is not this agvfmu's ``interface`` (None: it is).

    A pythonfmu FMU runs the agvfmu installed beside it, not the one it was built by: one built by
    another version numbers its variables as that one did, and its slave, running this one, then
    refuses the value references it is sent. A variable missing, added or numbered otherwise says so;
    a file that is no FMU is not this function's to judge (None).
    """
    try:
        with zipfile.ZipFile(path) as archive:
            root = ET.fromstring(archive.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None  # not an FMU at all: the caller's own check says so
    found = {str(v.get("name")): v.get("valueReference") for v in root.iter("ScalarVariable")}
    for spec in interface.variables:
        want = str(interface.value_reference(spec.name))
        if spec.name not in found:
            return f"it has no variable {spec.name!r}"
        if found[spec.name] != want:
            return f"it numbers {spec.name!r} {found[spec.name]}, this agvfmu {want}"
    extra = sorted(set(found) - {spec.name for spec in interface.variables})
    return f"it has a variable this agvfmu does not ({extra[0]!r})" if extra else None


def load_slave(script: Path) -> tuple[FmuInterface, str]:
    """The interface a slave script declares and its module docstring; checks the registration."""
    spec = importlib.util.spec_from_file_location(f"_agvfmu_build_{script.stem}", script)
    if spec is None or spec.loader is None:
        raise BuildError(f"cannot load slave script {script}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    classes = [
        obj for obj in vars(module).values()
        if isinstance(obj, type) and obj.__module__ == module.__name__ and hasattr(obj, "do_step")
    ]  # fmt: skip
    if len(classes) != 1:
        raise BuildError(f"{script} must define exactly one slave class, found {len(classes)}")
    slave = classes[0](instance_name="build", resources=str(script.parent))
    interface: FmuInterface = getattr(classes[0], "interface")  # noqa: B009 - a slave's class attribute
    registered = tuple(v.name for v in slave.vars.values())
    if slave.modelName != interface.model_identifier or registered != tuple(
        v.name for v in interface.variables
    ):
        raise BuildError(f"{script}: the slave does not register {interface.model_identifier}'s interface")
    return interface, module.__doc__ or ""


def rewrite_model_description(xml_text: bytes, interface: FmuInterface) -> bytes:
    """The model description pythonfmu wrote, completed from the FMU's interface."""
    root = ET.fromstring(xml_text)
    root.set("variableNamingConvention", "flat")
    root.set("description", interface.description)
    root.set("version", __version__)
    root.set("generationTool", f"agvfmu {__version__} (pythonfmu)")
    root.set("author", "agvfmu developers")
    root.set("license", "MIT")
    cosim = root.find("CoSimulation")
    log_categories = ET.Element("LogCategories")
    for name, text in LOG_CATEGORIES:
        ET.SubElement(log_categories, "Category", name=name, description=text)
    variables = root.find("ModelVariables")
    if cosim is None or variables is None:
        raise BuildError("pythonfmu's model description lacks CoSimulation or ModelVariables")
    specs = {spec.name: spec for spec in interface.variables}
    index: dict[str, int] = {}
    for position, element in enumerate(variables.findall("ScalarVariable"), start=1):
        name = element.get("name", "")
        if name not in specs:
            raise BuildError(f"variable {name!r} was registered without a declaration")
        index[name] = position
        _rewrite_variable(element, specs[name])
    if len(index) != len(specs):
        raise BuildError("declared variables and registered variables differ")

    used_types = sorted({s.declared_type for s in interface.variables if s.declared_type})
    used_units = sorted({DECLARED_TYPES[t][1] for t in used_types})
    units = ET.Element("UnitDefinitions")
    for unit in used_units:
        unit_element = ET.SubElement(units, "Unit", name=unit)
        ET.SubElement(unit_element, "BaseUnit", {k: str(v) for k, v in UNITS[unit].items()})
    types = ET.Element("TypeDefinitions")
    for type_name in used_types:
        quantity, unit = DECLARED_TYPES[type_name]
        simple = ET.SubElement(types, "SimpleType", name=type_name)
        ET.SubElement(simple, "Real", quantity=quantity, unit=unit)
    experiment = ET.Element("DefaultExperiment", experiment_attributes(interface))
    structure = _model_structure(interface.variables, index)

    for child in list(root):
        root.remove(child)
    for part in (cosim, units, types, log_categories, experiment, variables, structure):
        if part is not None:
            root.append(part)
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def experiment_attributes(interface: FmuInterface) -> dict[str, str]:
    """The DefaultExperiment element's attributes, from the interface."""
    experiment = interface.default_experiment
    return {
        "startTime": number_text(experiment.start_time),
        "stopTime": number_text(experiment.stop_time),
        "stepSize": number_text(experiment.step_size),
    }


def _rewrite_variable(element: ET.Element, spec: VariableSpec) -> None:
    element.set("description", spec.description)
    element.set("causality", spec.causality)
    element.set("variability", spec.variability)
    if spec.initial is None:
        element.attrib.pop("initial", None)
    else:
        element.set("initial", spec.initial)
    for child in list(element):
        element.remove(child)
    attributes: dict[str, str] = {}
    if spec.declared_type:
        attributes["declaredType"] = spec.declared_type
        attributes["unit"] = DECLARED_TYPES[spec.declared_type][1]
    if spec.min is not None:
        attributes["min"] = number_text(spec.min)
    if spec.max is not None:
        attributes["max"] = number_text(spec.max)
    if spec.causality != "output":
        attributes["start"] = start_text(spec)
    ET.SubElement(element, spec.type, attributes)


def _model_structure(specs: tuple[VariableSpec, ...], index: dict[str, int]) -> ET.Element:
    structure = ET.Element("ModelStructure")
    outputs = [s for s in specs if s.causality == "output"]
    if outputs:
        for tag, field in (("Outputs", "depends_on"), ("InitialUnknowns", "initial_depends_on")):
            group = ET.SubElement(structure, tag)
            for spec in sorted(outputs, key=lambda s: index[s.name]):
                try:
                    deps = sorted(index[name] for name in getattr(spec, field))
                except KeyError as missing:
                    raise BuildError(f"{spec.name} depends on undeclared {missing}") from None
                ET.SubElement(
                    group, "Unknown", index=str(index[spec.name]),
                    dependencies=" ".join(str(d) for d in deps),
                )  # fmt: skip
    return structure


def libpython_name() -> str:
    """The file name of this interpreter's shared libpython, "libpython3.X.so.1.0" (no folder).

    The guard asks the dynamic loader for it when neither AGVFMU_LIBPYTHON nor PYTHONHOME
    locates the library; it is CPython's soname, so a distribution's libpython of the same
    version answers to it.
    """
    name = str(sysconfig.get_config_var("INSTSONAME") or "")
    if not name.startswith("libpython") or ".so" not in name:
        name = f"libpython{sys.version_info.major}.{sys.version_info.minor}.so.1.0"
    return name


def libpython_path() -> str:
    """The shared libpython of this interpreter, or "" when it has none (a static build)."""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    folder = sysconfig.get_config_var("LIBDIR") or ""
    path = Path(folder) / name
    return str(path) if name.endswith(tuple(".so" + s for s in ("", ".1", ".1.0"))) and path.is_file() else ""


def compile_c(
    source: Path,
    target: Path,
    flags: list[str],
    what: str,
    shared: bool = True,
    fmi_version: str | None = None,
) -> Path:
    """Compile one C file with the system's C compiler and the standard's FMI headers on the path.

    The headers are agvfmu's copies of the FMI standard's release headers, in
    ``agvfmu/fmi/include/fmi2`` and ``fmi3`` (their README names the release of each).
    ``fmi_version`` "2.0" or "3.0" puts that version's folder on the include path; None puts
    both, for a source that chooses its version with a macro. ``CC`` chooses the compiler
    (default ``cc``, then ``gcc``); a failure is a BuildError that says ``what`` was being
    built and what the compiler said.
    """
    include = Path(__file__).resolve().parent / "include"
    folders: dict[str | None, list[Path]] = {"2.0": [include / "fmi2"], "3.0": [include / "fmi3"]}
    folders[None] = folders["2.0"] + folders["3.0"]
    if fmi_version not in folders:
        raise BuildError(f"building {what}: no FMI headers for version {fmi_version!r} (2.0 or 3.0)")
    chosen = os.environ.get("CC")
    compiler = (
        shlex.split(chosen) if chosen else [c for c in (shutil.which("cc") or shutil.which("gcc"),) if c]
    )
    if not compiler:
        raise BuildError(f"building {what} needs a C compiler: install gcc or set CC")
    headers = [f"-I{folder}" for folder in folders[fmi_version]]
    command = [*compiler, *(["-shared", "-fPIC"] if shared else []), "-O2", "-std=c99", "-Wall",
               *headers, *flags, "-o", str(target), str(source), "-ldl", "-lm"]  # fmt: skip
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    except OSError as error:  # the compiler itself is missing or not executable
        source_of = f"CC={chosen}" if chosen else compiler[0]
        raise BuildError(
            f"building {what} needs a C compiler: {source_of} cannot be run ({error.strerror}); "
            "install gcc or set CC to a C compiler"
        ) from None
    if done.returncode != 0:
        raise BuildError(f"compiling {what} failed:\n{done.stderr}")
    return target


def compile_guard(model_identifier: str, out_dir: Path, platform: str = "linux64") -> Path:
    """Compile the status guard (``guard.c``) that becomes the FMU's binary for ``platform``.

    Parameters
    ----------
    model_identifier : str
        The FMU's model identifier: the guard is ``<id>.so`` (``.dll``) and loads
        ``<id>_pythonfmu.so`` (``.dll``) from its own folder.
    out_dir : Path
        Where the guard is written.
    platform : str
        "linux64" (built for glibc 2.17 and newer) or "win64" (MinGW-w64, the Universal C
        runtime); both by zig (:mod:`agvfmu.fmi.toolchain`).

    Notes
    -----
    The guard knows only file *names* (pythonfmu's binary, ``libpython3.X.so.1.0``) and
    ``sys.platlibdir`` (where CPython keeps the standard library under its prefix), never a
    path of this machine; see ``guard.c`` for where it looks.
    """
    suffix = _GUARDED[platform]
    flags = [
        "-Wextra",
        f'-DAGV_INNER_LIBRARY="{model_identifier}_pythonfmu{suffix}"',
        f'-DAGV_LIBPYTHON_NAME="{libpython_name()}"',
        f'-DAGV_PLATLIBDIR="{sys.platlibdir}"',
    ]
    target = out_dir / PLATFORMS[platform].library_name(model_identifier)
    return compile_for(
        platform, [_GUARD_SOURCE], target, flags, "2.0", what="the FMUs' status guard", libraries=("dl",)
    )


def interface_guid(description: ET.Element) -> str:
    """The GUID of an FMU: a UUID (version 5) of what makes its interface.

    The model identifier, the CoSimulation capabilities, the variables (with their types,
    units, bounds and start values) and the model structure, as written in the model
    description; not the version, tool, date or documentation, so a rebuild or a new release
    with the same interface keeps the GUID.
    """
    cosim = description.find("CoSimulation")
    parts = [description.get("fmiVersion", ""), cosim.get("modelIdentifier", "") if cosim is not None else ""]
    for tag in ("CoSimulation", "UnitDefinitions", "TypeDefinitions", "ModelVariables", "ModelStructure"):
        element = description.find(tag)
        if element is not None:
            parts.append(ET.canonicalize(ET.tostring(element, encoding="unicode"), strip_text=True))
    digest = hashlib.sha256("\n".join(parts).encode()).hexdigest()
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"urn:agvfmu:{digest}"))


def _final_description(raw: bytes, interface: FmuInterface) -> bytes:
    """The FMU's model description: rewritten from the interface, with a GUID from it, undated."""
    root = ET.fromstring(rewrite_model_description(raw, interface))
    root.attrib.pop("generationDateAndTime", None)  # the build's time: not reproducible
    root.set("guid", "{" + interface_guid(root) + "}")
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def _carried_package(entries: dict[str, bytes]) -> dict[str, bytes]:
    """The entries without pythonfmu's build tooling, and its __init__ without the builder."""
    tooling = {f"resources/pythonfmu/{name}" for name in PYTHONFMU_BUILD_TOOLING}
    kept = {name: data for name, data in entries.items() if name not in tooling}
    if "resources/pythonfmu/__init__.py" in kept:
        kept["resources/pythonfmu/__init__.py"] = _PYTHONFMU_INIT
    return kept


def build_fmu(
    model_identifier: str,
    out_dir: Path,
    source_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Build one FMU into ``out_dir`` and return its path.

    ``progress`` is given a line per guard binary compiled, and a line before a platform's
    first compilation with zig's current cache (zig then builds that target's C library: up to
    minutes, once).
    """
    from pythonfmu.builder import FmuBuilder

    source = source_dir or fmu_source_dir()
    script = source / FMU_SCRIPTS[model_identifier]
    if not script.is_file():
        raise BuildError(f"slave script {script} not found")
    interface, _ = load_slave(script)
    if interface is not INTERFACES[model_identifier]:
        raise BuildError(f"{script} defines {interface.model_identifier}, expected {model_identifier}")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="agvfmu_build_") as tmp:
        work = Path(tmp)
        package = work / "agvfmu"
        package.mkdir()
        for name in _CARRIED:
            item, copy = _PACKAGE_ROOT / name, package / name
            copy.parent.mkdir(parents=True, exist_ok=True)
            if item.is_dir():
                shutil.copytree(item, copy, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy2(item, copy)
        docs = work / "documentation"
        docs.mkdir()
        page = render_documentation(interface, USER_GUIDE[model_identifier], libpython=libpython_name())
        (docs / "index.html").write_text(page, encoding="utf-8")
        raw = FmuBuilder.build_FMU(
            script,
            dest=work / "raw",
            project_files=[package],
            documentation_folder=docs,
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
        )
        entries = _carried_package(entries_of(Path(raw)))
        entries["modelDescription.xml"] = _final_description(entries["modelDescription.xml"], interface)
        entries["model.png"] = icon_of(model_identifier)
        for platform, suffix in _GUARDED.items():
            binary = f"binaries/{platform}/{model_identifier}{suffix}"
            if binary in entries:  # pythonfmu's binary goes beside the guard, which takes its place
                entries[f"binaries/{platform}/{model_identifier}_pythonfmu{suffix}"] = entries[binary]
                if progress is not None and is_cold(PLATFORMS[platform]):
                    progress(cold_note(PLATFORMS[platform]))
                started = time.monotonic()
                entries[binary] = compile_guard(model_identifier, work / platform, platform).read_bytes()
                if progress is not None:
                    progress(f"  {model_identifier} guard {platform}: {time.monotonic() - started:.1f} s")
        target = write_archive(out_dir / f"{model_identifier}.fmu", entries)
    return target


def build_fmus(out_dir: Path, source_dir: Path | None = None) -> dict[str, Path]:
    """Build AGVTracker, AGVPlant and AGVReference into ``out_dir``."""
    return {name: build_fmu(name, out_dir, source_dir) for name in FMU_SCRIPTS}
