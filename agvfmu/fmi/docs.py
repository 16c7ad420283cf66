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

__all__ = ["EQUATIONS", "plain_text", "equations_text", "render_documentation", "start_text", "number_text"]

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
) -> str:
    """documentation/index.html: what the FMU is, its variables with units, its equations."""
    rows = []
    for spec in interface.variables:
        cells = (
            spec.name, spec.causality, spec.type, spec.unit or "",
            "" if spec.causality == "output" else start_text(spec),
            "" if spec.min is None else number_text(spec.min), spec.description,
        )  # fmt: skip
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    python = ".".join(str(v) for v in sys.version_info[:3])
    name = interface.model_identifier
    notes = host_notes or _HOST_NOTES.format(python=python, libpython=html.escape(libpython or "none"))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{name}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #999;padding:2px 6px}}</style></head>
<body>
<h1>{name}</h1>
<p>{html.escape(description or interface.description)}</p>
<pre>{html.escape(plain_text(overview))}</pre>
<h2>Variables</h2>
<p>SI units, radians; headings counter-clockwise from +x in a right-handed world frame
(x east, y north). Look value references up by name in modelDescription.xml.</p>
<table><tr><th>name</th><th>causality</th><th>type</th><th>unit</th><th>start</th>
<th>min</th><th>description</th></tr>
{chr(10).join(rows)}
</table>
<h2>Equations</h2>
<p>The source of the agvfmu core functions this FMU evaluates, as built into it.</p>
<pre>{html.escape(equations_text(EQUATIONS[name]))}</pre>
{notes}
<p>agvfmu {__version__}</p>
</body></html>
"""
