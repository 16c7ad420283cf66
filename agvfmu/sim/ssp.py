"""The closed loop as an SSP 1.0 package that libcosim, OMSimulator and fmpy's master all run.

``models/AGVClosedLoop/`` holds the package's text, generated from the scenarios in
``models/*.toml`` (a test fails when it is stale). ``agvfmu build`` packs it with the freshly
built FMUs into ``build/AGVClosedLoop.ssp`` (and ``AGVClosedLoopNative.ssp``):

* ``SystemStructure.ssd``: the three FMUs (components ``reference``, ``tracker``, ``plant``),
  their twelve connections with units, and the default scenario (paper-circle) bound to each
  component (inline ``ssd:ParameterValues`` with the component's own variable names, which is
  where libcosim and OMSimulator read them). Step size annotations of each host that needs one:
  ``com.opensimulationplatform`` (``osp:FixedStepAlgorithm``, in DefaultExperiment; libcosim
  does not run a package without it) and ``org.openmodelica`` (``oms:FixedStepMaster`` on the
  system; OMSimulator does not import one without it).
* ``<scenario>.ssd``: the same system with that scenario bound and its experiment, one per
  scenario: the SSP standard lets a package carry several SSD files, and a host that loads one
  by name (libcosim: ``CosimExecution.from_ssp_file("<unzipped>/warehouse-route.ssd")``) runs
  that scenario unchanged.
* ``resources/<scenario>.ssv``: the scenario as one parameter set named by component path
  (``tracker.k1``), for hosts that take a set (fmpy's ``simulate_ssp(parameter_set=...)``,
  ``agvfmu simulate --ssp``), with an annotation holding its experiment, title, the paper's
  claim and the route as text.

Every value is a number: the route is AGVReference's numeric route table
(:func:`agvfmu.fmi.interface.route_table_values`), not the String ``route``, which
OMSimulator does not apply and fmpy's master cannot set.

Differences from our master (:mod:`agvfmu.sim.cosim`): fmpy's SSP master and libcosim are
Jacobi masters: outputs pass on only after every component stepped, so the tracker's command of
t_k acts over [t_(k+1), t_(k+2)] (one step late); fmpy starts every connection at 0 (the first
command is computed from zeros), libcosim passes the initial outputs on before the first step;
fmpy accumulates time (t += h), libcosim counts it in integer nanoseconds.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from ..errors import ScenarioError
from ..fmi.archive import write_archive
from ..fmi.interface import CONNECTIONS as INTERFACE_CONNECTIONS
from ..fmi.interface import (
    DEFAULT_EXPERIMENT,
    INTERFACES,
    REFERENCE,
    UNITS,
    route_of_values,
    route_table_values,
    route_text,
)
from ..paths import models_dir
from .scenarios import Scenario, list_scenarios, load_scenario

__all__ = [
    "SYSTEM_NAME",
    "COMPONENTS",
    "CONNECTIONS",
    "ssp_sources",
    "write_ssp_sources",
    "pack_ssp",
    "read_ssp_scenario",
    "host_parameters",
    "DEFAULT_SET",
]

SYSTEM_NAME = "AGVClosedLoop"
DEFAULT_SET = "paper-circle"
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "agv": "urn:agvfmu:scenario:1",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
_OSP = "com.opensimulationplatform"
_OMS = "org.openmodelica"
_EXPERIMENT_ANNOTATION = "agvfmu.scenario"
"""Type of the SSV annotation that carries a parameter set's experiment, title and claim."""

# component name -> FMU model identifier (and the scenario section of its parameters)
COMPONENTS = {"reference": "AGVReference", "tracker": "AGVTracker", "plant": "AGVPlant"}
_COMPONENT_OF = {model: name for name, model in COMPONENTS.items()}
CONNECTIONS = tuple(
    (_COMPONENT_OF[start], output, _COMPONENT_OF[end], input_)
    for start, output, end, input_ in INTERFACE_CONNECTIONS
)
"""(start component, start connector, end component, end connector)."""


def _connectors(model: str) -> list[tuple[str, str, str]]:
    """(name, kind, unit) of every Real input and output of an FMU, from its interface."""
    return [
        (spec.name, spec.causality, spec.unit or "1")
        for spec in INTERFACES[model].variables
        if spec.causality in ("input", "output") and spec.type == "Real"
    ]


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _xml(root: ET.Element) -> str:
    for prefix, uri in NS.items():  # the SSP prefixes rather than ns0, ns1 (done at use, not import)
        ET.register_namespace(prefix, uri)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def host_parameters(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The scenario's FMU parameters as every host can set them: by model identifier, numbers only.

    The route string becomes AGVReference's route table (``route`` keeps its default, "").
    """
    by_model = {model: dict(values) for model, values in scenario.fmu_parameters().items()}
    reference = by_model["AGVReference"]
    route = reference.pop("route", "")
    try:
        reference.update(route_table_values(route))
    except ValueError as error:
        raise ScenarioError(f"scenario {scenario.name!r}: {error}") from None
    return by_model


def system_structure(scenario: Scenario) -> str:
    """An SSD of the closed loop with ``scenario`` bound to the components, for every host."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=SYSTEM_NAME)
    system = ET.SubElement(root, _q("ssd", "System"), name=SYSTEM_NAME,
                           description="AGV trajectory tracking: reference -> tracker -> plant")  # fmt: skip
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    values = host_parameters(scenario)
    for name, model in COMPONENTS.items():
        component = ET.SubElement(
            elements, _q("ssd", "Component"), name=name,
            type="application/x-fmu-sharedlibrary", source=f"resources/{model}.fmu",
        )  # fmt: skip
        connectors = ET.SubElement(component, _q("ssd", "Connectors"))
        for connector, kind, unit in _connectors(model):
            element = ET.SubElement(connectors, _q("ssd", "Connector"), name=connector, kind=kind)
            ET.SubElement(element, _q("ssc", "Real"), unit=unit)
        # the component's own names: libcosim and OMSimulator read a component's bindings
        bindings = ET.SubElement(component, _q("ssd", "ParameterBindings"))
        binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
        inline = ET.SubElement(binding, _q("ssd", "ParameterValues"))
        inline.append(_parameter_set(scenario.name, values[model].items()))
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    for start, start_connector, end, end_connector in CONNECTIONS:
        ET.SubElement(
            connections, _q("ssd", "Connection"), startElement=start,
            startConnector=start_connector, endElement=end, endConnector=end_connector,
        )  # fmt: skip
    step = repr(scenario.step)
    master = _annotation(system, _OMS, "oms", "Annotations")
    information = ET.SubElement(master, _q("oms", "SimulationInformation"))
    ET.SubElement(information, _q("oms", "FixedStepMaster"), description="oms-ma", stepSize=step)
    units = ET.SubElement(root, _q("ssd", "Units"))
    used = sorted({u for model in COMPONENTS.values() for _, _, u in _connectors(model)})
    for unit in used:
        element = ET.SubElement(units, _q("ssc", "Unit"), name=unit)
        ET.SubElement(element, _q("ssc", "BaseUnit"), {k: str(v) for k, v in UNITS[unit].items()})
    experiment = ET.SubElement(
        root, _q("ssd", "DefaultExperiment"), startTime="0.0", stopTime=repr(scenario.stop_time)
    )
    algorithm = _annotation(experiment, _OSP, "osp", "Algorithm")
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=step)
    return _xml(root)


def _annotation(parent: ET.Element, kind: str, prefix: str, tag: str) -> ET.Element:
    """``parent/ssd:Annotations/ssc:Annotation[type=kind]/prefix:tag``, the element returned."""
    annotations = ET.SubElement(parent, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), type=kind)
    return ET.SubElement(annotation, _q(prefix, tag))


def _parameter_set(name: str, values: Any) -> ET.Element:
    root = ET.Element(_q("ssv", "ParameterSet"), version="1.0", name=name)
    parameters = ET.SubElement(root, _q("ssv", "Parameters"))
    for key, value in values:
        element = ET.SubElement(parameters, _q("ssv", "Parameter"), name=key)
        kind, text = _typed(value)
        ET.SubElement(element, _q("ssv", kind), value=text)
    return root


def _typed(value: Any) -> tuple[str, str]:
    if isinstance(value, bool):
        return "Boolean", "true" if value else "false"
    if isinstance(value, int):
        return "Integer", str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ScenarioError(f"a parameter value {value!r} cannot go into an SSV")
        return "Real", repr(value)
    return "String", str(value)


def parameter_set(scenario: Scenario) -> str:
    """resources/<scenario>.ssv: every FMU parameter of the scenario, by component path."""
    values = host_parameters(scenario)
    root = _parameter_set(
        scenario.name,
        ((f"{component}.{name}", value) for component, model in COMPONENTS.items()
         for name, value in values[model].items()),
    )  # fmt: skip
    # what a parameter set alone does not say: its experiment, title, the paper's claim, the route
    annotations = ET.SubElement(root, _q("ssv", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), type=_EXPERIMENT_ANNOTATION)
    ET.SubElement(
        annotation, _q("agv", "Scenario"), title=scenario.title, paperClaim=scenario.paper_claim,
        stopTime=repr(scenario.stop_time), stepSize=repr(scenario.step),
        route=str(scenario.reference.get("route", "")),
    )  # fmt: skip
    return _xml(root)


def _scenario_annotation(parameter_set: ET.Element) -> dict[str, Any]:
    """Title, claim, stop time and step of a parameter set, from its annotation (or {})."""
    for annotation in parameter_set.iterfind("ssv:Annotations/ssc:Annotation", NS):
        if annotation.get("type") == _EXPERIMENT_ANNOTATION:
            element = annotation.find("agv:Scenario", NS)
            if element is not None:
                try:
                    return {
                        "title": element.get("title", ""),
                        "paper_claim": element.get("paperClaim", ""),
                        "stop_time": float(element.get("stopTime", "nan")),
                        "step": float(element.get("stepSize", "nan")),
                        "route": element.get("route", ""),
                    }
                except ValueError:
                    raise ScenarioError("the parameter set's scenario annotation has a bad number") from None
    return {}


def ssp_sources() -> dict[str, str]:
    """The text files of the package, generated from the scenarios in ``models/``."""
    files = {"SystemStructure.ssd": system_structure(load_scenario(DEFAULT_SET))}
    for name in list_scenarios():
        scenario = load_scenario(name)
        files[f"{name}.ssd"] = system_structure(scenario)
        files[f"resources/{name}.ssv"] = parameter_set(scenario)
    return files


def source_dir() -> Path:
    return models_dir() / SYSTEM_NAME


def write_ssp_sources(folder: Path | None = None) -> Path:
    """Write :func:`ssp_sources` into ``models/AGVClosedLoop/`` (or ``folder``)."""
    target = folder or source_dir()
    for relative, text in ssp_sources().items():
        path = target / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return target


def pack_ssp(
    fmu_dir: Path,
    out: Path,
    sources: Path | None = None,
    tracker: Path | None = None,
    replace: Mapping[str, Path] | None = None,
) -> Path:
    """Zip the package text of ``sources`` (default models/AGVClosedLoop) with the built FMUs.

    ``tracker`` puts another tracker FMU (the native one) in the tracker component's place;
    ``replace`` does so for any component, by model identifier (``{"AGVPlant": path}``).
    """
    folder = sources or source_dir()
    if not (folder / "SystemStructure.ssd").is_file():
        raise ScenarioError(f"{folder} has no SystemStructure.ssd")
    fmus = {model: fmu_dir / f"{model}.fmu" for model in COMPONENTS.values()}
    if tracker is not None:
        fmus["AGVTracker"] = tracker
    fmus.update({model: Path(path) for model, path in (replace or {}).items()})
    out.parent.mkdir(parents=True, exist_ok=True)
    entries = {
        path.relative_to(folder).as_posix(): path.read_bytes()
        for path in sorted(folder.rglob("*"))
        if path.is_file() and not (path.suffix == ".ssd" and path.parent == folder)
    }
    for path in sorted(folder.glob("*.ssd")):  # SystemStructure.ssd and one per scenario
        ssd = ET.fromstring(path.read_text(encoding="utf-8"))
        for component in ssd.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
            model = COMPONENTS[component.get("name", "")]
            component.set("source", f"resources/{fmus[model].name}")
        entries[path.name] = _xml(ssd).encode("utf-8")
    entries.update({f"resources/{path.name}": path.read_bytes() for path in fmus.values()})
    write_archive(out, entries)  # reproducible: sorted, 0644, fixed time stamps
    return out


def _value(element: ET.Element) -> Any:
    for kind, convert in (("Real", float), ("Integer", int), ("String", str)):
        typed = element.find(f"ssv:{kind}", NS)
        if typed is not None:
            return convert(typed.get("value", ""))
    typed = element.find("ssv:Boolean", NS)
    if typed is not None:
        return typed.get("value") == "true"
    raise ScenarioError(f"parameter {element.get('name')!r} has no value")


def _reference_section(values: dict[str, Any], route: str, ssp: Path) -> dict[str, Any]:
    """The scenario's reference parameters of a set: its route table back as the route string.

    The set's annotated route text is taken when it is the table's route (so the scenario's own
    text comes back); otherwise the table's route is written out.
    """
    table = {k: v for k, v in values.items() if REFERENCE[k].encodes == "route"} if values else {}
    unknown = [k for k in values if k not in REFERENCE.parameters]
    if unknown:
        raise ScenarioError(f"{ssp}: AGVReference has no parameter {unknown[0]!r}")
    section = {k: v for k, v in values.items() if k not in table}
    try:
        segments = route_of_values(table)
        annotated = route_of_values(route_table_values(route)) if route.strip() else ()
    except ValueError as error:
        raise ScenarioError(f"{ssp}: the route table: {error}") from None
    if segments and not str(section.get("route", "")).strip():
        section["route"] = route if annotated == segments else route_text(table)
    section.setdefault("route", "")
    return section


def read_ssp_scenario(ssp: Path, name: str, unzip_to: Path) -> tuple[Scenario, dict[str, Path]]:
    """The scenario a package's parameter set describes, and the FMUs it carries.

    Returns
    -------
    (scenario, fmus)
        ``fmus`` maps model identifiers to the FMU files extracted into ``unzip_to``.
    """
    try:
        package = zipfile.ZipFile(ssp)
    except (OSError, zipfile.BadZipFile) as error:
        raise ScenarioError(f"{ssp}: not an SSP package: {error}") from None
    with package:
        names = set(package.namelist())
        resource = f"resources/{name}.ssv"
        if resource not in names:
            known = sorted(n[len("resources/") : -4] for n in names if n.endswith(".ssv"))
            raise ScenarioError(f"{ssp} has no parameter set {name!r} (it has: {', '.join(known)})")
        ssd = ET.fromstring(package.read("SystemStructure.ssd"))
        sources = {
            c.get("name"): c.get("source")
            for c in ssd.iterfind("ssd:System/ssd:Elements/ssd:Component", NS)
        }  # fmt: skip
        # the components are named as the scenario's sections
        sections: dict[str, dict[str, Any]] = {component: {} for component in COMPONENTS}
        parameter_set = ET.fromstring(package.read(resource))
        annotated = _scenario_annotation(parameter_set)
        for parameter in parameter_set.iterfind("ssv:Parameters/ssv:Parameter", NS):
            component, _, variable = (parameter.get("name") or "").partition(".")
            if component not in COMPONENTS:
                raise ScenarioError(f"{ssp}: {resource}: unknown component in {parameter.get('name')!r}")
            sections[component][variable] = _value(parameter)
        sections["reference"] = _reference_section(sections["reference"], annotated.pop("route", ""), ssp)
        fmus = {}
        for component, model in COMPONENTS.items():
            source = sources.get(component)
            if source is None or source not in names:
                raise ScenarioError(f"{ssp}: component {component!r} has no FMU in the package")
            fmus[model] = Path(package.extract(source, unzip_to))
    experiment = ssd.find("ssd:DefaultExperiment", NS)
    default = DEFAULT_EXPERIMENT.stop_time
    stop = float(experiment.get("stopTime", default)) if experiment is not None else default
    experiment_of_set = {"stop_time": stop, "step": DEFAULT_EXPERIMENT.step_size, **annotated}
    experiment_of_set["title"] = f"{experiment_of_set.get('title') or name} (from {ssp.name})"
    scenario = Scenario(
        name=name,
        **experiment_of_set,
        reference=sections["reference"],
        tracker=sections["tracker"],
        plant=sections["plant"],
    )
    scenario.validate()
    return scenario, fmus
