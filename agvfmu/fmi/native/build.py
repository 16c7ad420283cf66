"""Build the native FMUs: tracker, plant and reference in C, each for FMI 2.0 and FMI 3.0.

The C of each FMU is the shared FMI layer (``fmi2.c`` or ``fmi3.c`` over the one state
machine in ``agv_instance.c``), the model's own file (``tracker_model.c``, ``plant_model.c``,
``reference_model.c``: the model only) and the headers :mod:`agvfmu.fmi.native.codegen`
generates from the core and from :mod:`agvfmu.fmi.interface`. The model descriptions are
written from the same declarations as the pythonfmu FMUs', so each native FMU has its twin's
variables, value references, units, bounds and dependencies.

Files, for each model identifier M (``AGVTrackerNative``, ``AGVPlantNative``,
``AGVReferenceNative``):

* ``M.fmu``: FMI 2.0, binaries for ``linux64``, ``win64`` and ``darwin64``; sources listed in
  the model description's ``SourceFiles``. FMI 2.0 has no place to name a library, so the
  documentation says what a tool must pass: ``-lm`` when linking on Linux;
* ``M-fmi3.fmu``: FMI 3.0, binaries for ``x86_64-linux``, ``aarch64-linux``,
  ``x86_64-windows``, ``x86_64-darwin`` and ``aarch64-darwin``;
  ``sources/buildDescription.xml`` (which names libm).

Every binary is cross-compiled on this Linux machine by :mod:`agvfmu.fmi.toolchain` (zig's C
compiler; Linux for glibc 2.17 and newer) from exactly what the FMU's ``sources/`` holds, as
its recipe says (the listed files, ``sources/`` on the include path, libm), so a tool that
rebuilds an FMU from its sources gets the same binary. ``platforms="host"`` builds only this
machine's platform (fast: for tests). Every FMU carries its C in ``sources/`` and needs no
Python at all. The archives are written by :func:`agvfmu.fmi.archive.write_archive`
(reproducible: fixed timestamps, files 0644 and folders 0755, sorted entries), the binaries
are reproducible and stripped (no build path in them).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal
from xml.etree import ElementTree as ET

from ..._version import __version__
from ...errors import BuildError
from ..archive import write_archive
from ..build import LOG_CATEGORIES, experiment_attributes, icon_of, rewrite_model_description
from ..docs import USER_GUIDE, render_documentation
from ..interface import (
    DECLARED_TYPES,
    TIME_VALUE_REFERENCE,
    UNITS,
    FmuInterface,
    VariableSpec,
)
from ..toolchain import FMI_PLATFORMS, HOST_PLATFORM, PLATFORMS, build_all_platforms, cold_note, is_cold
from . import codegen

__all__ = [
    "MODEL_IDENTIFIER",
    "FMU_FILES",
    "NATIVE_FMUS",
    "NATIVE_MODELS",
    "VERSIONS",
    "fmu_file",
    "build_native",
    "build_native_fmu",
    "Platforms",
    "LINK_LIBRARIES",
    "Progress",
]

Progress = Callable[[str], None]
"""Called with one line of progress (a target compiled, a cache being warmed): what to show."""

NATIVE_MODELS: dict[str, str] = {
    "AGVTracker": "AGVTrackerNative",
    "AGVPlant": "AGVPlantNative",
    "AGVReference": "AGVReferenceNative",
}
"""The pythonfmu FMU's model identifier -> its native twin's."""
VERSIONS = ("2.0", "3.0")
_SHORT = {native: short for short, (native, _) in codegen.MODELS.items()}
Platforms = Literal["all", "host"]
"""Which FMI platforms a build gives binaries for: every one of the FMU's FMI version, or this
machine's only (:data:`agvfmu.fmi.toolchain.HOST_PLATFORM`)."""
LINK_LIBRARIES = ("m",)
"""What the binaries link beyond the C library (where it is separate: Linux)."""
_HERE = Path(__file__).resolve().parent
_LAYER = {"2.0": ("fmi2.c", "agv_instance.c"), "3.0": ("fmi3.c", "agv_instance.c")}
_HEADERS = ("agv_layer.h", "agv_math.h")


def fmu_file(model_identifier: str, version: str) -> str:
    """The file name of a native FMU: ``M.fmu`` (FMI 2.0) or ``M-fmi3.fmu`` (FMI 3.0)."""
    return f"{model_identifier}.fmu" if version == "2.0" else f"{model_identifier}-fmi3.fmu"


NATIVE_FMUS: dict[tuple[str, str], str] = {
    (native, version): fmu_file(native, version) for native in NATIVE_MODELS.values() for version in VERSIONS
}
"""(native model identifier, FMI version) -> file name, for all six."""
MODEL_IDENTIFIER = NATIVE_MODELS["AGVTracker"]
FMU_FILES = {version: fmu_file(MODEL_IDENTIFIER, version) for version in VERSIONS}
"""The native tracker's files by FMI version."""

_HOST_NOTES = """
<h2>Statuses and faults</h2>
<ul>
<li>An invalid parameter: ExitInitializationMode returns Error with a log message naming it.</li>
<li>A step size &lt;= 0, a communication point other than the FMU's time, or a step past the stop
time given to the FMU (SetupExperiment, EnterInitializationMode): Error.</li>
<li>A call in a state that does not allow it (a step before initialization, a fixed parameter
set after it, a value read before initialization mode in FMI 2.0, any call after Terminate):
Error, with a log line naming the call and the state. After an Error the FMU is in FMI's error
state: only reading values, restoring an FMU state, Reset and FreeInstance are allowed.</li>
<li>A NaN or infinite input, or an output that would not be finite: DoStep returns Discard with
a log message naming it; {discard}</li>
<li>FMU state get/set and serialization (the whole instance), reset, any number of instances.</li>
</ul>
<h2>Hosts</h2>
<p>A native C FMU: it needs no Python, no environment variables, only the C library and libm.
Binaries: {platforms} (cross-compiled on Linux; the Linux ones load on glibc 2.17 and newer).
The macOS binaries are checked from the file only (Mach-O, architecture, exported FMI
functions, linked libraries: libSystem alone); they have not been run.</p>
<h2>Building from the sources</h2>
<p>The C sources are in <code>sources/</code>: compile {files} with <code>sources/</code> and
the FMI {version} headers on the include path, into a shared library named after the model
identifier. {link} The <code>agv_*_equations.h</code> and <code>agv_*_law.h</code> headers
are the equations above, written as C by agvfmu from its Python core (they perform the same
floating-point operations in the same order, so the C gives the Python numbers).</p>
"""
_LINK = {
    "2.0": (
        "On Linux, link libm: pass <code>-lm</code> to the linker (FMI 2.0 has no place to name a "
        "library; on Windows and macOS the C runtime holds the maths functions). Without it the "
        "library loads only into a process that has libm already (a missing <code>sin</code> or "
        "<code>sincos</code> elsewhere). With fmpy: <code>build_platform_binary(folder, "
        "cmake_options={'CMAKE_C_STANDARD_LIBRARIES': '-lm'})</code>."
    ),
    "3.0": (
        "<code>sources/buildDescription.xml</code> lists the files and the library, libm "
        "(<code>-lm</code> on Linux). A tool that ignores its <code>Library</code> element must pass "
        "<code>-lm</code> itself; fmpy 0.3 does: <code>build_platform_binary(folder, "
        "cmake_options={'CMAKE_C_STANDARD_LIBRARIES': '-lm'})</code>."
    ),
}
_DISCARD = {
    "tracker": "the outputs are then zero and the next step with finite inputs is normal.",
    "plant": "the plant is left as it was and the step can be retried.",
    "reference": "the time stays where it was.",
}


def _interface(short: str) -> FmuInterface:
    native, interface = codegen.MODELS[short]
    return dataclasses.replace(
        interface,
        model_identifier=native,
        description=interface.description + " Native C build of the same equations (no Python needed).",
    )


def _sources(short: str, version: str, generated: dict[Path, str]) -> dict[str, bytes]:
    """File name -> content of the FMU's ``sources/``."""
    names = [*_LAYER[version], f"{short}_model.c", *_HEADERS]
    files = {name: (_HERE / name).read_bytes() for name in names}
    wanted = {f"agv_{short}_model.h"} | (
        {"agv_tracker_law.h"} if short == "tracker" else {f"agv_{short}_equations.h"}
    )
    if version == "3.0":
        wanted.add("agv_fmi3_unsupported.h")
        files["agv_fmi3_arrays.h"] = _arrays_header(_interface(short))
    for path, text in generated.items():
        if path.name in wanted:
            files[path.name] = text.encode("utf-8")
    return dict(sorted(files.items()))


def _c_files(short: str, version: str) -> list[str]:
    return [*_LAYER[version], f"{short}_model.c"]


def _start(spec: VariableSpec) -> str:
    if spec.type == "Boolean":
        return "true" if spec.start else "false"
    if spec.type == "Integer":
        return str(int(spec.start))
    return repr(float(spec.start))


def _log_categories(parent: ET.Element) -> None:
    categories = ET.SubElement(parent, "LogCategories")
    for name, text in LOG_CATEGORIES:
        ET.SubElement(categories, "Category", name=name, description=text)


def _model_description_2(short: str, info: FmuInterface, guid: str) -> bytes:
    native = info.model_identifier
    skeleton = ET.Element("fmiModelDescription", fmiVersion="2.0", modelName=native, guid=guid)
    ET.SubElement(
        skeleton, "CoSimulation", modelIdentifier=native, needsExecutionTool="false",
        canHandleVariableCommunicationStepSize="true", canInterpolateInputs="false",
        canBeInstantiatedOnlyOncePerProcess="false", canGetAndSetFMUstate="true",
        canSerializeFMUstate="true", canNotUseMemoryManagementFunctions="true",
    )  # fmt: skip
    variables = ET.SubElement(skeleton, "ModelVariables")
    for spec in info.variables:
        ET.SubElement(
            variables, "ScalarVariable", name=spec.name, valueReference=str(info.value_reference(spec.name))
        )
    root = ET.fromstring(rewrite_model_description(ET.tostring(skeleton), info))
    root.set("generationTool", f"agvfmu {__version__} (agvfmu.fmi.native)")
    cosim = root.find("CoSimulation")
    assert cosim is not None
    files = ET.SubElement(cosim, "SourceFiles")
    for name in _c_files(short, "2.0"):
        ET.SubElement(files, "File", name=name)
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def fmi3_variables(info: FmuInterface) -> list[tuple[VariableSpec, int, int]]:
    """The FMI 3.0 variables: (the first element's declaration, value reference, elements).

    An array (:attr:`VariableSpec.array`) is one variable with its first element's value
    reference; every other declaration is a scalar (elements 0).
    """
    grouped: list[tuple[VariableSpec, int, int]] = []
    for spec in info.variables:
        vr = info.value_reference(spec.name)
        if spec.array is not None and grouped and grouped[-1][0].array == spec.array:
            first, first_vr, count = grouped[-1]
            grouped[-1] = (first, first_vr, count + 1)
        else:
            grouped.append((spec, vr, 1 if spec.array is not None else 0))
    return grouped


def _fmi3_name(spec: VariableSpec) -> str:
    return spec.array if spec.array is not None else spec.name


def _model_description_3(info: FmuInterface, guid: str) -> bytes:
    native = info.model_identifier
    root = ET.Element(
        "fmiModelDescription", fmiVersion="3.0", modelName=native, instantiationToken=guid,
        description=info.description, author="agvfmu developers", version=__version__, license="MIT",
        generationTool=f"agvfmu {__version__} (agvfmu.fmi.native)", variableNamingConvention="flat",
    )  # fmt: skip
    ET.SubElement(
        root, "CoSimulation", modelIdentifier=native,
        canHandleVariableCommunicationStepSize="true", canGetAndSetFMUState="true",
        canSerializeFMUState="true", hasEventMode="false", providesIntermediateUpdate="false",
        canReturnEarlyAfterIntermediateUpdate="false",
    )  # fmt: skip
    used_types = sorted({s.declared_type for s in info.variables if s.declared_type} | {"Time"})
    units = ET.SubElement(root, "UnitDefinitions")
    for unit in sorted({DECLARED_TYPES[t][1] for t in used_types}):
        element = ET.SubElement(units, "Unit", name=unit)
        ET.SubElement(element, "BaseUnit", {k: str(v) for k, v in UNITS[unit].items()})
    types = ET.SubElement(root, "TypeDefinitions")
    for type_name in used_types:
        quantity, unit = DECLARED_TYPES[type_name]
        ET.SubElement(types, "Float64Type", name=type_name, quantity=quantity, unit=unit)
    _log_categories(root)
    ET.SubElement(root, "DefaultExperiment", experiment_attributes(info))
    variables = ET.SubElement(root, "ModelVariables")
    ET.SubElement(
        variables, "Float64", name="time", valueReference=str(TIME_VALUE_REFERENCE), causality="independent",
        variability="continuous", description="Simulation time", declaredType="Time", unit="s",
    )  # fmt: skip
    vr_of: dict[str, int] = {}  # every declared name -> the FMI 3.0 value reference it is read through
    for spec, vr, count in fmi3_variables(info):
        names = [spec.name] if count == 0 else [s.name for s in info.variables if s.array == spec.array]
        vr_of.update(dict.fromkeys(names, vr))
        description = spec.description if count == 0 else _ARRAY_DOC.get(spec.array or "", spec.description)
        attributes = {
            "name": _fmi3_name(spec), "valueReference": str(vr), "description": description,
            "causality": spec.causality, "variability": spec.variability,
        }  # fmt: skip
        if spec.initial:
            attributes["initial"] = spec.initial
        if spec.declared_type:
            attributes["declaredType"] = spec.declared_type
            attributes["unit"] = DECLARED_TYPES[spec.declared_type][1]
        if spec.min is not None:
            attributes["min"] = str(int(spec.min)) if spec.type == "Integer" else repr(float(spec.min))
        if spec.max is not None:
            attributes["max"] = str(int(spec.max)) if spec.type == "Integer" else repr(float(spec.max))
        if spec.causality != "output" and spec.type != "String":
            starts = [s for s in info.variables if s.array == spec.array] if count else [spec]
            attributes["start"] = " ".join(_start(s) for s in starts)
        element = ET.SubElement(variables, _FMI3_TYPES[spec.type], attributes)
        if count:
            ET.SubElement(element, "Dimension", start=str(count))
        if spec.causality != "output" and spec.type == "String":
            ET.SubElement(element, "Start", value=str(spec.start))
    structure = ET.SubElement(root, "ModelStructure")
    outputs = [s for s in info.variables if s.causality == "output"]
    for tag, field in (("Output", "depends_on"), ("InitialUnknown", "initial_depends_on")):
        for spec in outputs:
            deps = " ".join(str(d) for d in sorted({vr_of[n] for n in getattr(spec, field)}))
            ET.SubElement(structure, tag, valueReference=str(vr_of[spec.name]), dependencies=deps)
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


_ARRAY_DOC = {
    "route_length": "Route table, an element per row: length of a line segment (0 for an arc or unused row)",
    "route_radius": "Route table, an element per row: radius of an arc segment (0 for a line or unused row)",
    "route_angle": "Route table, an element per row: turn of an arc, left > 0 (0 for a line or unused row)",
}


def _arrays_header(info: FmuInterface) -> bytes:
    """``agv_fmi3_arrays.h``: the FMI 3.0 arrays as (first value reference, elements), for fmi3.c."""
    arrays = [(vr, count) for _, vr, count in fmi3_variables(info) if count]
    rows = ", ".join(f"{{{vr}u, {count}u}}" for vr, count in arrays) or "{0u, 0u}"
    text = f"""/* GENERATED by agvfmu.fmi.native.build from agvfmu.fmi.interface: the FMI 3.0 arrays of
 * {info.model_identifier}, each as its first element's value reference and its number of elements. */
#ifndef AGV_FMI3_ARRAYS_H
#define AGV_FMI3_ARRAYS_H

#include <stddef.h>

typedef struct {{
    unsigned first;
    unsigned count;
}} AgvArray;

#define AGV_N_ARRAYS {len(arrays)}u
static const AgvArray AGV_ARRAYS[] = {{{rows}}};

#endif
"""
    return text.encode("utf-8")


def _build_description(short: str, native: str) -> bytes:
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    configuration = ET.SubElement(root, "BuildConfiguration", modelIdentifier=native)
    files = ET.SubElement(configuration, "SourceFileSet", language="C99")
    for name in _c_files(short, "3.0"):
        ET.SubElement(files, "SourceFile", name=name)
    ET.SubElement(configuration, "Library", name="m")
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def _platform_names(version: str, platforms: Platforms) -> tuple[str, ...]:
    if platforms == "all":
        return FMI_PLATFORMS[version]
    if platforms == "host":
        return (HOST_PLATFORM[version],)
    raise BuildError(f"platforms must be 'all' or 'host', not {platforms!r}")


def build_native_fmu(
    model_identifier: str,
    version: str,
    out_dir: Path,
    generated: dict[Path, str] | None = None,
    platforms: Platforms = "all",
    progress: Progress | None = None,
) -> Path:
    """Build one native FMU into ``out_dir``.

    Parameters
    ----------
    model_identifier : str
        ``AGVTrackerNative``, ``AGVPlantNative`` or ``AGVReferenceNative``.
    version : str
        "2.0" or "3.0".
    out_dir : Path
        The folder the FMU is written to (created).
    generated : dict, optional
        :func:`agvfmu.fmi.native.codegen.generated_sources` (computed when not given).
    platforms : {"all", "host"}
        Binaries for every FMI platform of ``version`` (default) or for this machine's only.
    progress : callable, optional
        Given one line per binary compiled (and before the first binary of a target whose C
        library zig has not built yet: that one takes a minute or more, once).

    Returns
    -------
    Path
        The FMU (``M.fmu`` or ``M-fmi3.fmu``).

    Raises
    ------
    BuildError
        When zig is missing, a compilation fails or ``platforms`` is neither value.
    """
    short = _SHORT[model_identifier]
    names = _platform_names(version, platforms)
    generated = generated if generated is not None else codegen.generated_sources()
    info = _interface(short)
    sources = _sources(short, version, generated)
    guid = _guid(short, generated)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="agvfmu_native_") as tmp:
        folder = Path(tmp) / "sources"
        folder.mkdir()
        for name, data in sources.items():
            (folder / name).write_bytes(data)
        binaries = {}
        for name in names:
            # what a tool does from the FMU's recipe: the listed files, sources/ on the include path, libm
            cold = is_cold(PLATFORMS[name])
            if cold and progress is not None:
                progress(cold_note(PLATFORMS[name]))
            started = time.monotonic()
            binaries.update(
                build_all_platforms(
                    [folder / c for c in _c_files(short, version)],
                    Path(tmp) / "binaries",
                    model_identifier,
                    [f"-I{folder}"],
                    version,
                    platforms=(name,),
                    libraries=LINK_LIBRARIES,
                )  # fmt: skip
            )
            if progress is not None:
                progress(f"  {model_identifier} (FMI {version}) {name}: {time.monotonic() - started:.1f} s")
        documentation = render_documentation(
            info, _overview(short), _host_notes(short, version, names), fmi_version=version,
            rebuild=_rebuild_text(short, version),
        )  # fmt: skip
        description = (
            _model_description_2(short, info, guid) if version == "2.0" else _model_description_3(info, guid)
        )
        entries = {"modelDescription.xml": description, "documentation/index.html": documentation.encode()}
        if version == "2.0":
            entries["model.png"] = icon_of(model_identifier)
        else:
            entries["terminalsAndIcons/icon.png"] = icon_of(model_identifier)
        for name, binary in binaries.items():
            entries[f"binaries/{name}/{binary.name}"] = binary.read_bytes()
        if version == "3.0":
            entries["sources/buildDescription.xml"] = _build_description(short, model_identifier)
        entries.update({f"sources/{name}": data for name, data in sources.items()})
        return write_archive(out_dir / fmu_file(model_identifier, version), entries)


def _host_notes(short: str, version: str, names: tuple[str, ...]) -> str:
    return _HOST_NOTES.format(
        discard=_DISCARD[short], files=_sources_text(short, version), version=version,
        link=_LINK[version], platforms=", ".join(f"<code>{name}</code>" for name in names),
    )  # fmt: skip


def _rebuild_text(short: str, version: str) -> str:
    return (
        f"Compile {', '.join(_c_files(short, version))} from sources/ with sources/ and the FMI {version} "
        "headers on the include path, into a shared library named after the model identifier; link libm."
    )


def _guid(short: str, generated: dict[Path, str]) -> str:
    header = generated[codegen.GENERATED / f"agv_{short}_model.h"]
    return header.split('#define AGV_GUID "', 1)[1].split('"', 1)[0]


def _sources_text(short: str, version: str) -> str:
    return ", ".join(f"<code>{name}</code>" for name in _c_files(short, version))


def _overview(short: str) -> str:
    """What the FMU is, for the user of a tool (the pythonfmu twin's own text)."""
    return USER_GUIDE[codegen.MODELS[short][1].model_identifier]


def build_native(
    out_dir: Path, platforms: Platforms = "all", progress: Progress | None = None
) -> dict[tuple[str, str], Path]:
    """Build all six native FMUs into ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        The folder the FMUs are written to (created).
    platforms : {"all", "host"}
        Binaries for every FMI platform (default: what ``agvfmu build --native`` ships) or for
        this machine's only (linux64, x86_64-linux).
    progress : callable, optional
        Given a line per binary compiled, and a line before a target's first build that says
        zig is building that target's C library into its cache (minutes the first time).

    Returns
    -------
    dict
        (native model identifier, FMI version) -> path, e.g.
        ``{("AGVTrackerNative", "2.0"): out_dir / "AGVTrackerNative.fmu", ...}``.
    """
    for version in VERSIONS:
        _platform_names(version, platforms)  # a wrong value refused before any work
    generated = codegen.generated_sources()
    return {
        (native, version): build_native_fmu(native, version, out_dir, generated, platforms, progress)
        for native in NATIVE_MODELS.values()
        for version in VERSIONS
    }
