"""Each FMU's ``documentation/index.html``, rendered from what the FMU really is.

The variable table comes from the FMU's :class:`~agvfmu.fmi.interface.FmuInterface`; the
equations are the source of the core functions the FMU evaluates (so the page cannot drift
from the code); docstrings are shown as plain text, without reStructuredText roles.
"""

from __future__ import annotations

import html
import inspect
import re
import sys
from collections.abc import Callable, Sequence
from typing import Any

from .._version import __version__
from ..core import angles, kinematics, law, plant, trajectory
from .interface import FmuInterface, VariableSpec

__all__ = [
    "EQUATIONS",
    "USER_GUIDE",
    "plain_text",
    "equations_text",
    "render_documentation",
    "start_text",
    "number_text",
]

USER_GUIDE: dict[str, str] = {
    "AGVTracker": (
        "This FMU computes the wheel-speed commands that make a differential-drive AGV follow a "
        "reference trajectory, with the backstepping, Lyapunov-based time-varying feedback law "
        "given under Equations.\n\n"
        "Connect the reference (x_ref ... domega_ref, for instance from AGVReference) and the "
        "measured pose (x, y, theta, for instance from AGVPlant) to its inputs, and its wheel "
        "speeds omega_left, omega_right to the vehicle. Set the gains k1 ... k4 (all > 0), the "
        "vehicle's wheel radius and track width, and optionally a wheel-speed limit (both wheels "
        "are then scaled by one factor, so the commanded curvature is kept, and saturated is true).\n\n"
        "Its outputs depend directly on its inputs: set the inputs of a communication point, then "
        "read the command for that same point. A master that steps every FMU before passing "
        "values on (a Jacobi master) applies each command one communication step late."
    ),
    "AGVPlant": (
        "This FMU is a differential-drive AGV: wheel-speed commands in, measured pose and body "
        "velocity out. Over each communication step the commanded wheel speeds are held "
        "(zero-order hold) and the pose moves along the exact arc they give, so the result does "
        "not depend on the step size when the wheel dynamics are off.\n\n"
        "Optional, all off by default: a dead time between command and action, a first-order "
        "wheel lag, wheel acceleration and speed limits (integrated in internal steps of at most "
        "internal_step), and Gaussian noise on the measured pose (repeatable by noise_seed). "
        "Set the start pose x0, y0, theta0 and the wheel radius and track width."
    ),
    "AGVReference": (
        "This FMU generates the reference trajectory a tracker follows: pose, speed, yaw rate "
        "and their time derivatives at every communication point (after a step from t to t + h "
        "the outputs are the reference at t + h).\n\n"
        "With route empty and the route table empty it is a constant-curvature motion from the "
        "start pose at v_ref0 and omega_ref0 (a straight line when omega_ref0 = 0). A route such "
        "as 'line 4; arc 1 90; line 2' (arc: radius in m, angle in degrees, left positive) is "
        "driven at the cruise speed v_ref0 with half-cosine start and stop ramps of ramp_time "
        "seconds. Hosts that cannot set a String give the same route as a table of numbers: row "
        "i is a line as route_length_i = its length (route_radius_i = route_angle_i = 0) or an "
        "arc as route_radius_i, route_angle_i in radians (route_length_i = 0); unused rows stay 0. "
        "Set the string or the table, not both."
    ),
}
"""Model identifier -> what the FMU is and how to use it, for the user of a tool."""

_FMI3_TYPE_NAMES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}

EQUATIONS: dict[str, tuple[Callable[..., Any], ...]] = {
    "AGVTracker": (
        angles.wrap_angle, law.error_equations, law.law_equations, kinematics.wheel_speeds,
        kinematics.saturation_equations, law.lyapunov, law.lyapunov_rate,
    ),
    "AGVPlant": (
        kinematics.body_velocity, kinematics.arc_displacement, kinematics.sinc, plant.wheel_response,
        plant.DiffDrivePlant.step,
    ),
    "AGVReference": (
        trajectory.ConstantCurvature.sample, trajectory.Route.progress, trajectory.Route.sample,
        kinematics.arc_displacement, kinematics.sinc,
    ),
}  # fmt: skip
"""Model identifier -> the core functions whose source is the FMU's equations."""

_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`~?([^`]+)`")


def plain_text(docstring: str) -> str:
    """A docstring without reStructuredText markup: roles become their target's short name."""

    def short(match: re.Match[str]) -> str:
        target = match.group(1)
        return target.rsplit(".", 1)[-1] if match.group(0).split("`")[1].startswith("~") else target

    text = _ROLE.sub(short, inspect.cleandoc(docstring))
    return text.replace("``", "")


def equations_text(functions: Sequence[Callable[..., Any]]) -> str:
    """The source of each function, docstring as plain text, as the documentation shows it."""
    parts = []
    for function in functions:
        source = inspect.getsource(function)
        doc = function.__doc__ or ""
        if doc:  # drop the docstring from the code; it is shown above it as text
            source = re.sub(r'\n(\s*)(?:r?""")[\s\S]*?"""\n', "\n", source, count=1)
        source = inspect.cleandoc("\n" + source) if source.startswith(" ") else source
        name = f"{function.__module__}.{function.__qualname__}"
        parts.append(
            f"# {name}\n"
            + "".join(f"#   {line}\n".replace("#   \n", "#\n") for line in plain_text(doc).splitlines())
            + source.rstrip()
        )
    return "\n\n".join(parts) + "\n"


def number_text(value: float | int) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def start_text(spec: VariableSpec) -> str:
    """The start value as the model description writes it."""
    if spec.type == "Boolean":
        return "true" if spec.start else "false"
    if spec.type == "String":
        return str(spec.start)
    return number_text(spec.start)


_HOST_NOTES = """
<h2>Statuses and faults</h2>
<ul>
<li>An invalid parameter (a gain &lt;= 0, a wheel radius or track width &lt;= 0, a negative
limit, a bad route or route table, a route given both ways) makes
<code>fmi2ExitInitializationMode</code> return fmi2Error, with a log message naming the
parameter; no step is taken with it.</li>
<li>A step size &lt;= 0, or a communication point other than the FMU's time: fmi2Error and a
log message.</li>
<li>A NaN or infinite input: fmi2Discard from <code>fmi2DoStep</code> and a log message naming
the input. AGVTracker then outputs zero wheel speeds for that step and recovers on the next;
AGVPlant does not move (the step can be retried).</li>
<li>Fixed parameters cannot be changed after initialization (fmi2Error).</li>
<li>A step past the stop time given to <code>fmi2SetupExperiment</code>: fmi2Error.</li>
<li>After any fmi2Error the FMU is in FMI 2.0's error state: only getting values,
<code>fmi2SetFMUstate</code>, <code>fmi2Reset</code> and <code>fmi2FreeInstance</code> are
allowed; everything else returns fmi2Error with a log line.</li>
<li><code>canGetAndSetFMUstate</code> and <code>canSerializeFMUstate</code>: the state is
complete (wheel speeds, dead-time queue, noise generator, time).</li>
</ul>
<h2>Running outside Python (Modelica and Simulink-style tools, C hosts)</h2>
<p>This FMU is built with pythonfmu: it runs the slave class found in <code>resources/</code> in
an embedded CPython. It carries the parts of agvfmu it needs (<code>agvfmu.core</code>,
<code>agvfmu.fmi.interface</code>, <code>agvfmu.fmi.slave</code>) and pythonfmu's Python part,
and it needs only the Python standard library (no numpy, no agvfmu installed).</p>
<p>The FMU's linux64 and win64 binaries are agvfmu's status guard, which forwards every call to
pythonfmu's binary beside it (<code>binaries/linux64/MODEL_pythonfmu.so</code>,
<code>binaries/win64/MODEL_pythonfmu.dll</code>) and maps logged errors to fmi2Error. The FMU
holds no path of the machine it was built on. A host that is not itself Python must provide
the interpreter:</p>
<ul>
<li><code>PYTHONHOME=/path/to/python/prefix</code> of the CPython whose libpython is loaded
(required on Linux, and checked: before Python starts the guard looks for
<code>$PYTHONHOME/lib/python3.X/os.py</code>; without it, or with PYTHONHOME unset, in which case
CPython would take the standard library of whatever <code>python3</code> is first on PATH,
<code>fmi2Instantiate</code> returns NULL with a log line saying what to set);</li>
<li>libpython in the process: the guard loads it itself, from <code>AGVFMU_LIBPYTHON</code> if
set, else from <code>$PYTHONHOME/lib/{libpython}</code> if that file exists, else
<code>{libpython}</code> by name through the dynamic loader (<code>LD_LIBRARY_PATH</code>, the
system's library folders); or preload it with
<code>LD_PRELOAD=/path/to/libpython3.X.so.1.0</code>;</li>
<li><code>PYTHONPATH</code> is not needed: <code>resources/</code> is put on
<code>sys.path</code> by the FMU itself.</li>
</ul>
<p>Linux: the guard is built for glibc 2.17 and newer, but pythonfmu's own binary behind it needs
glibc 2.32 and libstdc++ from GCC 12 (GLIBCXX_3.4.30): on an older system the guard loads and
<code>fmi2Instantiate</code> returns NULL with the loader's message naming the missing version
(the native FMUs, AGVTrackerNative and its siblings, need only glibc 2.17).</p>
<p>Windows (win64): pythonfmu's DLL imports <code>python3.dll</code> (CPython's stable ABI) and
the Visual C++ runtime (<code>MSVCP140.dll</code>, <code>VCRUNTIME140.dll</code>,
<code>VCRUNTIME140_1.dll</code>). The guard loads <code>python3.dll</code> from
<code>AGVFMU_LIBPYTHON</code> (a path), else <code>%PYTHONHOME%&#92;python3.dll</code>, else through
the DLL search path (PATH); PYTHONHOME may be left unset there, since CPython then takes the
standard library beside <code>python3X.dll</code>, which the guard checks
(<code>Lib&#92;os.py</code>) before Python starts. Without Python, <code>fmi2Instantiate</code> returns
NULL with a log line saying what to set.</p>
<p>Built with CPython {python}; tested on linux64 in fmpy and in a C host (dlopen,
fmi2Instantiate with callbacks, fmi2DoStep loop, fmi2Terminate, fmi2FreeInstance). The win64
guard is tested under Wine as far as Wine can go without a Windows CPython: it loads, exports
every FMI 2.0 function, and without Python refuses to instantiate with its log line; the calls
forwarded to pythonfmu's DLL are the same C as on linux64 but have not been run on Windows.
After an fmi2Fatal (a Python exception in the slave, a bug) the guard refuses every later call
with a log line, and <code>fmi2FreeInstance</code> frees only the guard.
An installed agvfmu of another version on the host's <code>sys.path</code> is imported in
preference to the carried copy: keep them the same or leave agvfmu uninstalled there.</p>
"""


def render_documentation(
    interface: FmuInterface,
    overview: str,
    host_notes: str | None = None,
    libpython: str = "",
    description: str | None = None,
    fmi_version: str = "2.0",
    rebuild: str | None = None,
) -> str:
    """documentation/index.html: what the FMU is, its variables with units, its equations.

    ``interface`` names the FMU (its model identifier is the page's title); ``overview`` is
    what the FMU is for its user; the variable types are FMI ``fmi_version``'s (Float64 and
    Int32 in FMI 3.0, whose arrays are one row); ``rebuild`` says how to rebuild it.
    """
    rows = []
    seen_arrays: set[str] = set()
    for spec in interface.variables:
        type_name = _FMI3_TYPE_NAMES[spec.type] if fmi_version == "3.0" else spec.type
        name = spec.name
        if fmi_version == "3.0" and spec.array is not None:
            if spec.array in seen_arrays:
                continue
            seen_arrays.add(spec.array)
            count = sum(1 for s in interface.variables if s.array == spec.array)
            name, type_name = spec.array, f"{type_name}[{count}]"
        description = spec.description
        if name == spec.array:  # the array's row: what each element is, not the first one
            description = description.replace(" row 1: ", ", an element per row: ")
        cells = (
            name, spec.causality, type_name, spec.unit or "",
            "" if spec.causality == "output" else start_text(spec),
            "" if spec.min is None else number_text(spec.min), description,
        )  # fmt: skip
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    python = ".".join(str(v) for v in sys.version_info[:3])
    name = interface.model_identifier
    equations_of = name.removesuffix("Native")
    notes = host_notes or _HOST_NOTES.format(python=python, libpython=html.escape(libpython or "none"))
    how = rebuild or (
        f"Install agvfmu {__version__} (pip install agvfmu=={__version__}) and run "
        "<code>agvfmu build --out FOLDER</code>; the slave script is in <code>resources/</code>."
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{name}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #999;padding:2px 6px}}</style></head>
<body>
<h1>{name}</h1>
<p>{html.escape(description or interface.description)}</p>
{"".join(f"<p>{html.escape(part)}</p>{chr(10)}" for part in plain_text(overview).split(chr(10) + chr(10)))}
<h2>Variables</h2>
<p>SI units, radians; headings counter-clockwise from +x in a right-handed world frame
(x east, y north). Look value references up by name in modelDescription.xml.</p>
<table><tr><th>name</th><th>causality</th><th>type</th><th>unit</th><th>start</th>
<th>min</th><th>description</th></tr>
{chr(10).join(rows)}
</table>
<h2>Equations</h2>
<p>The source of the agvfmu core functions this FMU evaluates, as built into it.</p>
<pre>{html.escape(equations_text(EQUATIONS[equations_of]))}</pre>
{notes}
<h2>Rebuilding</h2>
<p>{how}</p>
<p>agvfmu {__version__}, by the agvfmu developers, MIT licence.</p>
</body></html>
"""
