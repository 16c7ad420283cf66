"""Build AGVTrackerNative: the tracker as a C co-simulation FMU, FMI 2.0 and FMI 3.0.

The C comes from :mod:`agvfmu.fmi.native.codegen` (the law traced from agvfmu.core; the
variable table from :data:`agvfmu.fmi.interface.TRACKER`) and ``agv_tracker_native.c`` (the
FMI state machine), compiled with the FMI headers vendored in ``agvfmu/fmi/include``. The
model descriptions are written from the same declarations as the pythonfmu tracker's, so both
have the same variables, units, bounds and dependencies.

* ``AGVTrackerNative.fmu``: FMI 2.0, ``binaries/linux64``, sources listed in the model
  description's ``SourceFiles``;
* ``AGVTrackerNative-fmi3.fmu``: FMI 3.0, ``binaries/x86_64-linux``, ``sources/buildDescription.xml``.

Both carry their C sources in ``sources/`` (they compile with the FMI headers of their
version; ``-DAGV_FMI_VERSION=3`` selects 3.0) and need no Python at all.
"""

from __future__ import annotations

import dataclasses
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from ..._version import __version__
from ..build import compile_c, experiment_attributes, rewrite_model_description
from ..docs import render_documentation
from ..interface import DECLARED_TYPES, TRACKER, UNITS, FmuInterface
from . import codegen

__all__ = ["MODEL_IDENTIFIER", "FMU_FILES", "build_native"]

MODEL_IDENTIFIER = "AGVTrackerNative"
FMU_FILES = {"2.0": f"{MODEL_IDENTIFIER}.fmu", "3.0": f"{MODEL_IDENTIFIER}-fmi3.fmu"}
_RUNTIME = Path(__file__).resolve().parent / "agv_tracker_native.c"
_PLATFORM = {"2.0": "linux64", "3.0": "x86_64-linux"}

_HOST_NOTES = """
<h2>Statuses and faults</h2>
<ul>
<li>An invalid parameter (a gain, wheel radius or track width &lt;= 0, a negative limit, a
non-finite value): ExitInitializationMode returns Error with a log message naming it.</li>
<li>A step size &lt;= 0 or a communication point other than the FMU's time: Error.</li>
<li>A NaN or infinite input: zero outputs, DoStep returns Discard with a log message naming the
input; the next step with finite inputs is normal.</li>
<li>FMU state get/set and serialization, reset, several instances.</li>
</ul>
<h2>Hosts</h2>
<p>A native C FMU: it needs no Python, no environment variables, only libm. The C sources are in
<code>sources/</code> (compile <code>agv_tracker_native.c</code> with the FMI headers of this
FMU's version{define}); the equations in <code>agv_tracker_law.h</code> are generated from
agvfmu's Python law by agvfmu.fmi.native.codegen, never edited by hand.</p>
"""


def _info() -> FmuInterface:
    return dataclasses.replace(
        TRACKER,
        model_identifier=MODEL_IDENTIFIER,
        description=TRACKER.description + " Native C build of the same law (no Python needed).",
    )


def _sources() -> dict[str, str]:
    files = {path.name: text for path, text in codegen.generated_sources().items()}
    files[_RUNTIME.name] = _RUNTIME.read_text(encoding="utf-8")
    return files


def _model_description_2(info: FmuInterface, guid: str) -> bytes:
    skeleton = ET.Element("fmiModelDescription", fmiVersion="2.0", modelName=MODEL_IDENTIFIER, guid=guid)
    ET.SubElement(
        skeleton, "CoSimulation", modelIdentifier=MODEL_IDENTIFIER, needsExecutionTool="false",
        canHandleVariableCommunicationStepSize="true", canInterpolateInputs="false",
        canBeInstantiatedOnlyOncePerProcess="false", canGetAndSetFMUstate="true",
        canSerializeFMUstate="true", canNotUseMemoryManagementFunctions="true",
    )  # fmt: skip
    categories = ET.SubElement(skeleton, "LogCategories")
    for name in ("logStatusError", "logStatusDiscard", "logAll"):
        ET.SubElement(categories, "Category", name=name)
    variables = ET.SubElement(skeleton, "ModelVariables")
    for vr, spec in enumerate(info.variables):
        ET.SubElement(variables, "ScalarVariable", name=spec.name, valueReference=str(vr))
    root = ET.fromstring(rewrite_model_description(ET.tostring(skeleton), info))
    root.set("generationTool", f"agvfmu {__version__} (agvfmu.fmi.native)")
    cosim = root.find("CoSimulation")
    assert cosim is not None
    files = ET.SubElement(cosim, "SourceFiles")
    ET.SubElement(files, "File", name=_RUNTIME.name)
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def _model_description_3(info: FmuInterface, guid: str) -> bytes:
    root = ET.Element(
        "fmiModelDescription", fmiVersion="3.0", modelName=MODEL_IDENTIFIER, instantiationToken=guid,
        description=info.description, author="agvfmu", version=__version__, license="MIT",
        generationTool=f"agvfmu {__version__} (agvfmu.fmi.native)", variableNamingConvention="flat",
    )  # fmt: skip
    ET.SubElement(
        root, "CoSimulation", modelIdentifier=MODEL_IDENTIFIER,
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
    categories = ET.SubElement(root, "LogCategories")
    for name, text in (
        ("logStatusError", "errors"),
        ("logStatusDiscard", "discarded steps"),
        ("logAll", "all"),
    ):
        ET.SubElement(categories, "Category", name=name, description=text)
    ET.SubElement(root, "DefaultExperiment", experiment_attributes(info))
    variables = ET.SubElement(root, "ModelVariables")
    time_vr = len(info.variables)  # after every declared variable, as agv_tracker_model.h says
    vr = {spec.name: i for i, spec in enumerate(info.variables)}
    ET.SubElement(
        variables, "Float64", name="time", valueReference=str(time_vr), causality="independent",
        variability="continuous", description="Simulation time", declaredType="Time", unit="s",
    )  # fmt: skip
    for spec in info.variables:
        attributes = {
            "name": spec.name, "valueReference": str(vr[spec.name]), "description": spec.description,
            "causality": spec.causality, "variability": spec.variability,
        }  # fmt: skip
        if spec.initial:
            attributes["initial"] = spec.initial
        if spec.declared_type:
            attributes["declaredType"] = spec.declared_type
            attributes["unit"] = DECLARED_TYPES[spec.declared_type][1]
        if spec.min is not None:
            attributes["min"] = repr(float(spec.min))
        if spec.causality != "output":
            attributes["start"] = repr(float(spec.start))
        ET.SubElement(variables, "Float64" if spec.type == "Real" else spec.type, attributes)
    structure = ET.SubElement(root, "ModelStructure")
    outputs = [s for s in info.variables if s.causality == "output"]
    for tag, field in (("Output", "depends_on"), ("InitialUnknown", "initial_depends_on")):
        for spec in outputs:
            deps = " ".join(str(d) for d in sorted(vr[n] for n in getattr(spec, field)))
            ET.SubElement(structure, tag, valueReference=str(vr[spec.name]), dependencies=deps)
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def _build_description() -> bytes:
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    configuration = ET.SubElement(root, "BuildConfiguration", modelIdentifier=MODEL_IDENTIFIER)
    files = ET.SubElement(configuration, "SourceFileSet", language="C99")
    ET.SubElement(files, "SourceFile", name=_RUNTIME.name)
    ET.SubElement(files, "PreprocessorDefinition", name="AGV_FMI_VERSION", value="3")
    ET.SubElement(configuration, "Library", name="m")
    ET.indent(root)
    return bytes(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def _compile(version: str, sources: Path, target: Path) -> None:
    flags = [f"-DAGV_FMI_VERSION={version[0]}", f"-I{sources}"]
    compile_c(
        sources / _RUNTIME.name, target, flags, f"AGVTrackerNative (FMI {version})", fmi_version=version
    )


def build_native(out_dir: Path) -> dict[str, Path]:
    """Build both variants into ``out_dir``; returns {"2.0": path, "3.0": path}."""
    info = _info()
    sources = _sources()
    guid = codegen.guid()
    out_dir.mkdir(parents=True, exist_ok=True)
    built = {}
    with tempfile.TemporaryDirectory(prefix="agvfmu_native_") as tmp:
        folder = Path(tmp) / "sources"
        folder.mkdir()
        for name, text in sources.items():
            (folder / name).write_text(text, encoding="utf-8")
        for version, filename in FMU_FILES.items():
            binary = Path(tmp) / f"{version}.so"
            _compile(version, folder, binary)
            notes = _HOST_NOTES.format(define=" and -DAGV_FMI_VERSION=3" if version == "3.0" else "")
            documentation = render_documentation(
                TRACKER, codegen.__doc__ or "", notes, description=info.description
            )
            description = (_model_description_2 if version == "2.0" else _model_description_3)(info, guid)
            target = out_dir / filename
            with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as fmu:
                fmu.writestr("modelDescription.xml", description)
                fmu.write(binary, f"binaries/{_PLATFORM[version]}/{MODEL_IDENTIFIER}.so")
                for name in sorted(sources):
                    fmu.write(folder / name, f"sources/{name}")
                if version == "3.0":
                    fmu.writestr("sources/buildDescription.xml", _build_description())
                fmu.writestr("documentation/index.html", documentation)
            built[version] = target
    return built
