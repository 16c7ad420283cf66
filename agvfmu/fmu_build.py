"""Build the three FMUs from ``fmu_src/`` with pythonfmu, and make their descriptions clean.

pythonfmu writes a modelDescription.xml without units, declared types, bounds, dependencies or
InitialUnknowns. The build rewrites it from the slaves' own variable declarations
(:class:`agvfmu.fmi_slave.VariableSpec`), so each variable is still declared once, and renders
each FMU's ``documentation/index.html`` from the same declarations.

Each FMU carries :mod:`agvfmu.core`, :mod:`agvfmu.fmi_slave` and pythonfmu's Python part in
its resources, so it runs where agvfmu is not installed. It needs Python (with the standard
library only: no numpy) and pythonfmu's binary, which is inside the FMU.
"""

from __future__ import annotations

import html
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

from ._version import __version__
from .errors import BuildError
from .fmi_slave import DECLARED_TYPES, UNITS, VariableSpec
from .paths import fmu_source_dir

__all__ = ["FMU_SCRIPTS", "build_fmus", "build_fmu", "rewrite_model_description"]

FMU_SCRIPTS: dict[str, str] = {
    "AGVTracker": "agv_tracker.py",
    "AGVPlant": "agv_plant.py",
    "AGVReference": "agv_reference.py",
}
"""Model identifier -> slave script in ``fmu_src/``."""

_PACKAGE_ROOT = Path(__file__).resolve().parent
_GUARD_SOURCE = _PACKAGE_ROOT / "fmi_guard.c"
_CARRIED = ("__init__.py", "_version.py", "fmi_slave.py", "core")
_DEFAULT_EXPERIMENT = {"startTime": "0", "stopTime": "20", "stepSize": "0.01"}


@dataclass(frozen=True)
class SlaveInfo:
    """What the build reads off an instantiated slave."""

    model_name: str
    description: str
    module_doc: str
    variables: tuple[VariableSpec, ...]


def load_slave(script: Path) -> SlaveInfo:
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
    return SlaveInfo(
        slave.modelName, classes[0].description, module.__doc__ or "", tuple(slave.agv_variables)
    )


def _number(value: float | int) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def _start_text(spec: VariableSpec) -> str:
    if spec.type == "Boolean":
        return "true" if spec.start else "false"
    if spec.type == "String":
        return str(spec.start)
    return _number(spec.start)


def rewrite_model_description(xml_text: bytes, info: SlaveInfo) -> bytes:
    """The model description pythonfmu wrote, completed from the slave's declarations."""
    root = ET.fromstring(xml_text)
    root.set("variableNamingConvention", "flat")
    root.set("description", info.description)
    root.set("version", __version__)
    root.set("generationTool", f"agvfmu {__version__} (pythonfmu)")
    cosim = root.find("CoSimulation")
    log_categories = root.find("LogCategories")
    variables = root.find("ModelVariables")
    if cosim is None or variables is None:
        raise BuildError("pythonfmu's model description lacks CoSimulation or ModelVariables")
    specs = {spec.name: spec for spec in info.variables}
    index: dict[str, int] = {}
    for position, element in enumerate(variables.findall("ScalarVariable"), start=1):
        name = element.get("name", "")
        if name not in specs:
            raise BuildError(f"variable {name!r} was registered without a declaration")
        index[name] = position
        _rewrite_variable(element, specs[name])
    if len(index) != len(specs):
        raise BuildError("declared variables and registered variables differ")

    used_types = sorted({s.declared_type for s in info.variables if s.declared_type})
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
    experiment = ET.Element("DefaultExperiment", _DEFAULT_EXPERIMENT)
    structure = _model_structure(info.variables, index)

    for child in list(root):
        root.remove(child)
    for child in (cosim, units, types, log_categories, experiment, variables, structure):
        if child is not None:
            root.append(child)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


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
        attributes["min"] = _number(spec.min)
    if spec.max is not None:
        attributes["max"] = _number(spec.max)
    if spec.causality != "output":
        attributes["start"] = _start_text(spec)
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


_HOST_NOTES = """
<h2>Statuses and faults</h2>
<ul>
<li>An invalid parameter (a gain &lt;= 0, a wheel radius or track width &lt;= 0, a negative
limit, a bad route) makes <code>fmi2ExitInitializationMode</code> return fmi2Error, with a
log message naming the parameter; no step is taken with it.</li>
<li>A step size &lt;= 0, or a communication point other than the FMU's time: fmi2Error and a
log message.</li>
<li>A NaN or infinite input: fmi2Discard from <code>fmi2DoStep</code> and a log message naming
the input. AGVTracker then outputs zero wheel speeds for that step and recovers on the next;
AGVPlant does not move (the step can be retried).</li>
<li>Fixed parameters cannot be changed after initialization (fmi2Error).</li>
<li><code>canGetAndSetFMUstate</code> and <code>canSerializeFMUstate</code>: the state is
complete (wheel speeds, dead-time queue, noise generator, time).</li>
</ul>
<h2>Running outside Python (Modelica and Simulink-style tools, C hosts)</h2>
<p>This FMU is built with pythonfmu: it runs the slave class found in <code>resources/</code> in
an embedded CPython. It carries the parts of agvfmu it needs (<code>agvfmu.core</code>,
<code>agvfmu.fmi_slave</code>) and pythonfmu's Python part, and it needs only the Python
standard library (no numpy, no agvfmu installed).</p>
<p>The FMU's linux64 binary is agvfmu's status guard, which forwards every call to pythonfmu's
binary beside it (<code>binaries/linux64/MODEL_pythonfmu.so</code>) and maps logged errors to
fmi2Error. A host that is not itself Python must provide the interpreter:</p>
<ul>
<li><code>PYTHONHOME=/path/to/python/prefix</code> of a CPython 3.10 or newer, so the standard
library is found (required);</li>
<li>libpython in the process: the guard loads it itself, from <code>AGVFMU_LIBPYTHON</code> if
set, else from the path it was built against ({libpython}); or preload it with
<code>LD_PRELOAD=/path/to/libpython3.X.so.1.0</code>;</li>
<li><code>PYTHONPATH</code> is not needed: <code>resources/</code> is put on
<code>sys.path</code> by the FMU itself.</li>
</ul>
<p>Built and tested with CPython {python} on linux64, in fmpy and in a C host (dlopen,
fmi2Instantiate with callbacks, fmi2DoStep loop, fmi2Terminate, fmi2FreeInstance).
The win64 binary is pythonfmu's own, without the guard: there a Python failure is fmi2Fatal.
An installed agvfmu of another version on the host's <code>sys.path</code> is imported in
preference to the carried copy: keep them the same or leave agvfmu uninstalled there.</p>
"""


def render_documentation(info: SlaveInfo, host_notes: str | None = None, equations: str | None = None) -> str:
    """documentation/index.html: what the FMU is, its variables with units, its equations."""
    rows = []
    for spec in info.variables:
        cells = (
            spec.name, spec.causality, spec.type, spec.unit or "",
            "" if spec.causality == "output" else _start_text(spec),
            "" if spec.min is None else _number(spec.min), spec.description,
        )  # fmt: skip
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    python = ".".join(str(v) for v in sys.version_info[:3])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{info.model_name}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #999;padding:2px 6px}}</style></head>
<body>
<h1>{info.model_name}</h1>
<p>{html.escape(info.description)}</p>
<pre>{html.escape(info.module_doc.strip())}</pre>
<h2>Variables</h2>
<p>SI units, radians; headings counter-clockwise from +x in a right-handed world frame
(x east, y north). Look value references up by name in modelDescription.xml.</p>
<table><tr><th>name</th><th>causality</th><th>type</th><th>unit</th><th>start</th>
<th>min</th><th>description</th></tr>
{chr(10).join(rows)}
</table>
<h2>Equations</h2>
<pre>{html.escape(equations or EQUATIONS[info.model_name])}</pre>
{host_notes or _HOST_NOTES.format(python=python, libpython=html.escape(libpython_path() or "none"))}
<p>agvfmu {__version__}</p>
</body></html>
"""


EQUATIONS = {
    "AGVTracker": """\
Tracking error (robot frame):
  x_e     =  cos(theta) (x_ref - x) + sin(theta) (y_ref - y)
  y_e     = -sin(theta) (x_ref - x) + cos(theta) (y_ref - y)
  theta_e =  wrap(theta_ref - theta)  in (-pi, pi]

Law, in evaluation order, with s(w) = w / sqrt(1 + w^2), c(w) = 1 / sqrt(1 + w^2):
  omega    = omega_ref + 2 k3 v_ref y_e cos(theta_e/2) + k4 sin(theta_e/2)
  dtheta_e = omega_ref - omega
  dy_e     = -omega x_e + v_ref sin(theta_e)
  domega   = domega_ref + 2 k3 (dy_e v_ref + y_e dv_ref) cos(theta_e/2)
             - k3 v_ref y_e sin(theta_e/2) dtheta_e + (k4/2) cos(theta_e/2) dtheta_e
  xbar_e   = x_e - k1 s(omega) y_e
  v        = v_ref cos(theta_e) + k1 s(omega) (omega x_e - v_ref sin(theta_e))
             - k1 c(omega) / (1 + omega^2) domega y_e + k2 xbar_e

Wheel speeds (r = wheel_radius, b = track_width):
  omega_right = (v + omega b/2) / r,  omega_left = (v - omega b/2) / r
  if wheel_speed_max > 0 and max(|omega_left|, |omega_right|) > wheel_speed_max:
      both scaled by wheel_speed_max / max(...)  (curvature kept), saturated = true

Lyapunov function V = xbar_e^2/2 + y_e^2/2 + (2/k3)(1 - cos(theta_e/2)),
dV/dt = -k2 xbar_e^2 - k1 omega s(omega) y_e^2 - (k4/k3) sin^2(theta_e/2) <= 0.
""",
    "AGVPlant": """\
v = r (omega_right + omega_left) / 2,  omega = r (omega_right - omega_left) / b
dx/dt = v cos(theta), dy/dt = v sin(theta), dtheta/dt = omega

Over a step h with wheel speeds held (zero-order hold), exactly:
  x += v h sinc(omega h / 2) cos(theta + omega h / 2)
  y += v h sinc(omega h / 2) sin(theta + omega h / 2)
  theta += omega h
With wheel_lag T: d(omega_wheel)/dt = (command - omega_wheel) / T; with wheel_accel_max a:
|d(omega_wheel)/dt| <= a; with dead_time D: the command given at t acts at t + D.
Measured pose = true pose + N(0, noise_position_std^2) on x, y, N(0, noise_heading_std^2)
on theta (seeded by noise_seed).
""",
    "AGVReference": """\
Constant curvature (route = ""), tau = t:
  theta_ref = theta_ref0 + omega_ref0 tau
  (x_ref, y_ref) = (x_ref0, y_ref0) + v_ref0 tau sinc(omega_ref0 tau / 2)
                   * (cos, sin)(theta_ref0 + omega_ref0 tau / 2)
  v_ref = v_ref0, omega_ref = omega_ref0, dv_ref = domega_ref = 0

Route: arc length s(t) with a half-cosine ramp of duration T = ramp_time to cruise speed V:
  v = V (1 - cos(pi t / T)) / 2 on the way up, V cruising, mirrored at the stop;
  on a segment of curvature kappa (0 for a line, +-1/R for an arc):
  omega_ref = kappa v_ref, domega_ref = kappa dv_ref.
At a join the curvature jumps, so omega_ref steps; its impulse is not delivered.
""",
}


def libpython_path() -> str:
    """The shared libpython of this interpreter, or "" when it has none (a static build)."""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    folder = sysconfig.get_config_var("LIBDIR") or ""
    path = Path(folder) / name
    return str(path) if name.endswith(tuple(".so" + s for s in ("", ".1", ".1.0"))) and path.is_file() else ""


def compile_c(source: Path, target: Path, flags: list[str], what: str, shared: bool = True) -> Path:
    """Compile one C file with the system's C compiler and fmpy's FMI headers on the path.

    ``CC`` chooses the compiler (default ``cc``, then ``gcc``); a failure is a BuildError that
    says ``what`` was being built and what the compiler said.
    """
    import fmpy

    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not compiler:
        raise BuildError(f"building {what} needs a C compiler: install gcc or set CC")
    headers = Path(fmpy.__file__).parent / "c-code"
    command = [compiler, *(["-shared", "-fPIC"] if shared else []), "-O2", "-std=c99", "-Wall",
               f"-I{headers}", *flags, "-o", str(target), str(source), "-ldl", "-lm"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise BuildError(f"compiling {what} failed:\n{done.stderr}")
    return target


def compile_guard(model_identifier: str, out_dir: Path) -> Path:
    """Compile the status guard (``fmi_guard.c``) that becomes the FMU's linux64 binary."""
    flags = ["-Wextra", f'-DAGV_INNER_LIBRARY="{model_identifier}_pythonfmu.so"',
             f'-DAGV_LIBPYTHON="{libpython_path()}"']  # fmt: skip
    return compile_c(_GUARD_SOURCE, out_dir / f"{model_identifier}.so", flags, "the FMUs' status guard")


def build_fmu(model_identifier: str, out_dir: Path, source_dir: Path | None = None) -> Path:
    """Build one FMU into ``out_dir`` and return its path."""
    from pythonfmu.builder import FmuBuilder

    source = source_dir or fmu_source_dir()
    script = source / FMU_SCRIPTS[model_identifier]
    if not script.is_file():
        raise BuildError(f"slave script {script} not found")
    info = load_slave(script)
    if info.model_name != model_identifier:
        raise BuildError(f"{script} defines {info.model_name}, expected {model_identifier}")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="agvfmu_build_") as tmp:
        work = Path(tmp)
        package = work / "agvfmu"
        package.mkdir()
        for name in _CARRIED:
            item = _PACKAGE_ROOT / name
            if item.is_dir():
                shutil.copytree(item, package / name, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy2(item, package / name)
        docs = work / "documentation"
        docs.mkdir()
        (docs / "index.html").write_text(render_documentation(info), encoding="utf-8")
        raw = FmuBuilder.build_FMU(
            script,
            dest=work / "raw",
            project_files=[package],
            documentation_folder=docs,
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
        )
        linux_binary = f"binaries/linux64/{model_identifier}.so"
        guard = compile_guard(model_identifier, work) if sys.platform.startswith("linux") else None
        target = out_dir / f"{model_identifier}.fmu"
        with (
            zipfile.ZipFile(raw) as source_zip,
            zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as target_zip,
        ):
            for item in source_zip.infolist():
                name, data = item.filename, source_zip.read(item.filename)
                if name == "modelDescription.xml":
                    data = rewrite_model_description(data, info)
                elif name == linux_binary and guard is not None:
                    # pythonfmu's binary goes beside the guard, which becomes the FMU's binary
                    target_zip.write(guard, linux_binary)
                    name = f"binaries/linux64/{model_identifier}_pythonfmu.so"
                target_zip.writestr(name, data)
    return target


def build_fmus(out_dir: Path, source_dir: Path | None = None) -> dict[str, Path]:
    """Build AGVTracker, AGVPlant and AGVReference into ``out_dir``."""
    return {name: build_fmu(name, out_dir, source_dir) for name in FMU_SCRIPTS}
