"""Generate the native tracker's C from the one definition of the law.

The core writes each piece of the tracker once, over the operations it is handed:
error_equations and law_equations (agvfmu.core.law), wheel_speeds and saturation_equations
(agvfmu.core.kinematics). :mod:`.trace` calls them on tracer values instead of numbers: every
arithmetic operation, comparison and elementary function a tracer meets is recorded once, as
one node of a straight-line program (a node already recorded is reused, which removes common
subexpressions). The program is printed here as C99, one ``const`` temporary per node, in the
order Python evaluated it; so the C performs the same IEEE operations in the same order as the
Python law on floats, and gives the same numbers. The only primitives the C gets by hand are
the elementary functions of libm (``sin``, ``cos``, ``sqrt``, ``fabs``) and
``agv_wrap_angle``, the C twin of agvfmu.core.wrap_angle (floor modulo, as Python's ``%``), in
``agv_math.h``.

Nothing but agvfmu's own code decides the output: no computer-algebra package, no version
string. The GUID is a hash of the tracker's declared variables and of the traced program (its
operations, not its printing), so it changes exactly when the interface or the equations do.

``python -m agvfmu.fmi.native.codegen`` rewrites the files in ``generated/``; a test fails
when the files in the repository differ from what this module generates.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...core.kinematics import body_velocity, wheel_speeds
from ...core.law import ReferenceSample
from ...core.plant import DEAD_TIME_TOLERANCE, DiffDrivePlant, wheel_response
from ...core.trajectory import Arc, ConstantCurvature, Line, Route
from ..interface import PLANT, REFERENCE, TRACKER, FmuInterface, VariableSpec
from .trace import (
    INPUTS,
    MATH,
    OUTPUTS,
    PARAMETERS,
    Kernel,
    Leaf,
    Namespace,
    Node,
    Program,
    Traced,
    TrackerEquations,
    Tree,
    needed,
    retarget,
    select,
    trace_kernel,
    trace_tracker,
)

__all__ = [
    "INPUTS",
    "PARAMETERS",
    "OUTPUTS",
    "TrackerEquations",
    "Program",
    "trace_tracker",
    "generate_law_header",
    "generate_model_header",
    "generate_fmi3_stubs",
    "guid",
    "generated_sources",
    "write_generated",
    "LAW_HEADER",
    "MODEL_HEADER",
    "FMI3_STUBS",
    "FMI3_FUNCTION_TYPES",
]

LAW_HEADER = Path(__file__).resolve().parent / "generated" / "agv_tracker_law.h"
MODEL_HEADER = LAW_HEADER.parent / "agv_tracker_model.h"
FMI3_STUBS = LAW_HEADER.parent / "agv_fmi3_unsupported.h"
FMI3_FUNCTION_TYPES = Path(__file__).resolve().parents[1] / "include" / "fmi3" / "fmi3FunctionTypes.h"
"""The FMI 3.0 function types, vendored from the standard (see ``agvfmu/fmi/include``)."""

_BINARY = {
    "add": "+", "sub": "-", "mul": "*", "div": "/", "gt": ">", "lt": "<", "ge": ">=", "le": "<=", "eq": "==",
    "ne": "!=",
}  # fmt: skip
_CALLS = {
    "sin": "sin", "cos": "cos", "sqrt": "sqrt", "fabs": "fabs", "exp": "exp", "copysign": "copysign",
    "wrap": "agv_wrap_angle",
}  # fmt: skip


# -- printing --------------------------------------------------------------------------------


def _names(program: Program) -> list[str]:
    """What each node is called in the C: inputs by name, constants as literals, t0, t1, ..."""
    names, temporaries = [], 0
    for node in program.nodes:
        if node.op == "input":
            names.append(str(node.args[0]))
        elif node.op == "const":
            text = repr(float.fromhex(str(node.args[0])))
            names.append(f"({text})" if text.startswith("-") else text)
        else:
            names.append(f"t{temporaries}")
            temporaries += 1
    return names


def _expression(node: Node, names: list[str]) -> str:
    a = [names[int(i)] for i in node.args]
    if node.op in _BINARY:
        return f"{a[0]} {_BINARY[node.op]} {a[1]}"
    if node.op == "and":
        return f"{a[0]} && {a[1]}"
    if node.op == "neg":
        return f"-{a[0]}"
    if node.op == "select":
        return f"{a[0]} ? {a[1]} : {a[2]}"
    if node.op in _CALLS:
        return f"{_CALLS[node.op]}({', '.join(a)})"
    raise ValueError(f"no C for the operation {node.op!r}")


def generate_law_header(program: Program | None = None) -> str:
    """The text of ``agv_tracker_law.h``: one static function evaluating the tracker."""
    program = program or trace_tracker()
    stage_at: dict[int, list[str]] = {}
    for name, start in program.stages:
        stage_at.setdefault(start, []).append(name)
    names = _names(program)
    body = []
    for i, node in enumerate(program.nodes):
        if i in stage_at:
            body.append(f"    /* {', '.join(stage_at[i])} */")
        if node.op in ("input", "const"):
            continue
        kind = "int" if node.boolean else "double"
        body.append(f"    const {kind} {names[i]} = {_expression(node, names)};")
    body += [f"    out->{name} = {names[i]};" for name, i in program.outputs]
    inputs = "".join(f"    const double {n} = in[{i}];\n" for i, n in enumerate(INPUTS))
    parameters = "".join(f"    const double {n} = p[{i}];\n" for i, n in enumerate(PARAMETERS))
    fields = "".join(f"    double {n};\n" for n in OUTPUTS[:-1]) + f"    int {OUTPUTS[-1]};\n"
    return f"""/* GENERATED by agvfmu.fmi.native.codegen from agvfmu.core (error_equations, law_equations,
 * wheel_speeds, saturation_equations), traced in Python's evaluation order.
 * Do not edit: regenerate with  python -m agvfmu.fmi.native.codegen
 * Inputs in[]: {", ".join(INPUTS)}
 * Parameters p[]: {", ".join(PARAMETERS)}
 */
#ifndef AGV_TRACKER_LAW_H
#define AGV_TRACKER_LAW_H

#include <math.h>

typedef struct {{
{fields}}} AgvTrackerOutput;

#include "agv_math.h" /* agv_wrap_angle: the C twin of agvfmu.core.wrap_angle */

static void agv_tracker_equations(const double in[{len(INPUTS)}], const double p[{len(PARAMETERS)}],
                                  AgvTrackerOutput *out) {{
{inputs}{parameters}{chr(10).join(body)}
}}

#endif
"""


def _kernel_names(kernel: Kernel) -> dict[int, str]:
    names = {i: n for n, i in kernel.parameters}
    for i, node in enumerate(kernel.nodes):
        if i in names:
            continue
        if node.op == "const":
            text = repr(float.fromhex(str(node.args[0])))
            names[i] = f"({text})" if text.startswith("-") else text
        elif node.op != "input":
            names[i] = f"t{i}"
    return names


def _emit(kernel: Kernel, tree: Tree, names: dict[int, str], done: set[int], indent: str) -> list[str]:
    stop = done | {i for _, i in kernel.parameters}
    roots = tree.outputs or () if isinstance(tree, Leaf) else (tree.condition,)
    lines = []
    fresh = sorted(
        i for i in needed(kernel.nodes, roots, stop) if kernel.nodes[i].op not in ("input", "const")
    )
    for i in fresh:
        node = kernel.nodes[i]
        kind = "int" if node.boolean else "double"
        lines.append(
            f"{indent}const {kind} {names[i]} = {_expression(node, [names.get(j, '') for j in range(i)])};"
        )
    inner = done | set(fresh)
    if isinstance(tree, Leaf):
        assert tree.outputs is not None
        lines += [f"{indent}*{o} = {names[i]};" for o, i in zip(kernel.outputs, tree.outputs, strict=True)]
        return lines
    lines.append(f"{indent}if ({names[tree.condition]}) {{")
    lines += _emit(kernel, tree.if_true, names, inner, indent + "    ")
    lines.append(f"{indent}}} else {{")
    lines += _emit(kernel, tree.if_false, names, inner, indent + "    ")
    lines.append(f"{indent}}}")
    return lines


def kernel_c(kernel: Kernel) -> str:
    """The C text of one kernel: a static function, outputs through pointers."""
    names = _kernel_names(kernel)
    signature = [f"double {n}" for n, _ in kernel.parameters] + [f"double *{o}" for o in kernel.outputs]
    body = _emit(kernel, kernel.tree, names, set(), "    ")
    return (
        f"/* {kernel.source} */\n"
        f"static void {kernel.name}({', '.join(signature)}) {{\n" + "\n".join(body) + "\n}\n"
    )


# -- the plant's and the reference's kernels -------------------------------------------------


def _plant_kernels() -> tuple[Kernel, ...]:
    move = retarget(DiffDrivePlant._move)

    def run_move(v: dict[str, Traced]) -> Any:
        vehicle = Namespace(wheel_radius=v["wheel_radius"], track_width=v["track_width"])
        plant = Namespace(x=v["x"], y=v["y"], theta=v["theta"], vehicle=vehicle)
        move(plant, v["left"], v["right"], v["dt"])
        return plant.x, plant.y, plant.theta

    def run_response(v: dict[str, Traced]) -> Any:
        exp, copysign = MATH.exp, MATH.copysign
        args = (v["w"], v["target"], v["dt"], v["lag"], v["accel"])
        return wheel_response(*args, exp, copysign, select, some_lag=True, some_accel=True)

    def vehicle(v: dict[str, Traced]) -> Namespace:
        return Namespace(wheel_radius=v["wheel_radius"], track_width=v["track_width"])

    geometry = ("wheel_radius", "track_width")
    return (
        trace_kernel(
            "agv_plant_move", "agvfmu.core.DiffDrivePlant._move (body_velocity, arc_displacement, sinc)",
            ("x", "y", "theta", "left", "right", "dt") + geometry, ("x_out", "y_out", "theta_out"), run_move,
        ),
        trace_kernel(
            "agv_wheel_response", "agvfmu.core.plant.wheel_response (lag and limit both possible)",
            ("w", "target", "dt", "lag", "accel"), ("w_out", "mean_out"), run_response,
        ),
        trace_kernel(
            "agv_wheel_speeds", "agvfmu.core.kinematics.wheel_speeds", ("v", "omega") + geometry,
            ("left_out", "right_out"), lambda v: wheel_speeds(v["v"], v["omega"], vehicle(v)),
        ),
        trace_kernel(
            "agv_body_velocity", "agvfmu.core.kinematics.body_velocity", ("left", "right") + geometry,
            ("v_out", "omega_out"), lambda v: body_velocity(v["left"], v["right"], vehicle(v)),
        ),
    )  # fmt: skip


_SAMPLE = tuple(f"{n}_out" for n in ReferenceSample._fields)


def _reference_kernels() -> tuple[Kernel, ...]:
    constant = retarget(ConstantCurvature.sample)
    progress = retarget(Route.progress)
    sample = retarget(Route.sample, bisect=Namespace(bisect_right=lambda starts, s: 1))
    setup = retarget(Route.__post_init__, check_finite=lambda owner, name, value: value)

    def run_constant(v: dict[str, Traced]) -> Any:
        names = ("x0", "y0", "theta0", "v", "omega", "t0")
        return tuple(constant(Namespace(**{n: v[n] for n in names}), v["t"]))

    def run_progress(v: dict[str, Traced]) -> Any:
        names = ("cruise_speed", "ramp_time", "t0", "duration", "length")
        return progress(Namespace(**{n: v[n] for n in names}), v["t"])

    def run_sample(v: dict[str, Traced]) -> Any:
        route = Namespace(
            progress=lambda t: (v["s"], v["v"], v["dv"]), segments=(None,),
            _starts=((v["seg_x"], v["seg_y"], v["seg_theta"], v["seg_kappa"]),), _s_starts=(v["seg_s"],),
        )  # fmt: skip
        return tuple(sample(route, 0.0))

    def run_setup(v: dict[str, Traced]) -> Any:
        segments = tuple(Namespace(length=v[f"length{i}"], curvature=v[f"curvature{i}"]) for i in range(3))
        route = Namespace(
            segments=segments, x0=v["x0"], y0=v["y0"], theta0=v["theta0"], t0=v["t0"],
            cruise_speed=v["cruise_speed"], ramp_time=v["ramp_time"], length=v["total"],
        )  # fmt: skip
        setup(route)
        return route

    def cut(route: Any) -> tuple[dict[str, Any], tuple[Any, ...]]:
        # one iteration of the loop over segments: from segment 1's start to segment 2's
        x, y, theta, _ = route._starts[1]
        before = {"x": x, "y": y, "theta": theta, "s": route._s_starts[1]}
        before.update(length=route.segments[1].length, curvature=route.segments[1].curvature)
        x, y, theta, _ = route._starts[2]
        return before, (x, y, theta, route._s_starts[2])

    setup_inputs = ("x0", "y0", "theta0", "t0", "cruise_speed", "ramp_time", "total") + tuple(
        f"{kind}{i}" for i in range(3) for kind in ("length", "curvature")
    )

    def run_arc(v: dict[str, Traced]) -> Any:
        arc = Namespace(radius=v["radius"], angle=v["angle"])
        return retarget(Arc.length.fget)(arc), retarget(Arc.curvature.fget)(arc)  # type: ignore[attr-defined]

    return (
        trace_kernel(
            "agv_constant_curvature", "agvfmu.core.ConstantCurvature.sample",
            ("t", "x0", "y0", "theta0", "v", "omega", "t0"), _SAMPLE, run_constant,
        ),
        trace_kernel(
            "agv_route_progress", "agvfmu.core.Route.progress (the start and stop ramps)",
            ("t", "cruise_speed", "ramp_time", "t0", "duration", "length"), ("s_out", "v_out", "dv_out"),
            run_progress,
        ),
        trace_kernel(
            "agv_route_sample", "agvfmu.core.Route.sample, on the segment the C found by bisection",
            ("s", "v", "dv", "seg_x", "seg_y", "seg_theta", "seg_kappa", "seg_s"), _SAMPLE, run_sample,
        ),
        trace_kernel(
            "agv_route_join", "agvfmu.core.Route.__post_init__, one iteration of its loop over segments",
            setup_inputs, ("x_out", "y_out", "theta_out", "s_out"), run_setup, cut=cut,
            loop_inputs=("length1", "curvature1"),
        ),
        trace_kernel(
            "agv_route_duration", "agvfmu.core.Route.duration", ("length", "cruise_speed", "ramp_time"),
            ("duration_out",), lambda v: (retarget(Route.duration.fget)(Namespace(**v)),),  # type: ignore[attr-defined]
        ),
        trace_kernel(
            "agv_arc_segment", "agvfmu.core.Arc.length and Arc.curvature", ("radius", "angle"),
            ("length_out", "curvature_out"), run_arc,
        ),
        trace_kernel(
            "agv_line_segment", "agvfmu.core.Line.length and Line.curvature", ("length",),
            ("length_out", "curvature_out"),
            lambda v: (v["length"], retarget(Line.curvature.fget)(Namespace(length=v["length"]))),  # type: ignore[attr-defined]
        ),
    )  # fmt: skip


def plant_kernels() -> tuple[Kernel, ...]:
    """The plant's equations as C kernels (traced from agvfmu.core.plant and kinematics)."""
    return _plant_kernels()


def reference_kernels() -> tuple[Kernel, ...]:
    """The reference's equations as C kernels (traced from agvfmu.core.trajectory)."""
    return _reference_kernels()


_CONSTANTS: dict[str, dict[str, tuple[str, float]]] = {
    "plant": {"AGV_DEAD_TIME_TOLERANCE": ("agvfmu.core.plant.DEAD_TIME_TOLERANCE", DEAD_TIME_TOLERANCE)},
    "reference": {},
}
"""The core's named constants the hand-written C uses, by model."""


def generate_kernels_header(model: str, kernels: tuple[Kernel, ...]) -> str:
    """The text of ``agv_<model>_equations.h``: the core's constants, one C function per kernel."""
    guard = f"AGV_{model.upper()}_EQUATIONS_H"
    sources = "".join(f" *   {k.name}: {k.source}\n" for k in kernels)
    constants = "".join(
        f"#define {name} {float(value)!r} /* {where} */\n"
        for name, (where, value) in _CONSTANTS[model].items()
    )
    body = constants + "\n" + "\n".join(kernel_c(k) for k in kernels)
    return f"""/* GENERATED by agvfmu.fmi.native.codegen from agvfmu.core: the {model}'s equations, each
 * traced from the core's own code on every path it can take (an if of the Python is an if here).
 * Do not edit: regenerate with  python -m agvfmu.fmi.native.codegen
{sources} */
#ifndef {guard}
#define {guard}

#include <math.h>

{body}
#endif
"""


# -- the variable tables, the GUIDs and the rest of the FMI 3.0 interface --------------------

GENERATED = LAW_HEADER.parent
MODELS: dict[str, tuple[str, FmuInterface]] = {
    "tracker": ("AGVTrackerNative", TRACKER),
    "plant": ("AGVPlantNative", PLANT),
    "reference": ("AGVReferenceNative", REFERENCE),
}
"""Short name -> (native model identifier, the interface it has exactly)."""

_IMPLEMENTED_FMI3 = {
    "GetVersion", "InstantiateCoSimulation", "FreeInstance", "SetDebugLogging",
    "EnterInitializationMode", "ExitInitializationMode", "Terminate", "Reset", "GetFloat64",
    "SetFloat64", "GetBoolean", "SetBoolean", "GetInt32", "SetInt32", "GetString", "SetString",
    "GetFMUState", "SetFMUState", "FreeFMUState", "SerializedFMUStateSize", "SerializeFMUState",
    "DeserializeFMUState", "EnterStepMode", "DoStep",
}  # fmt: skip
_C_TYPES = {"Real": "AGV_REAL", "Integer": "AGV_INTEGER", "Boolean": "AGV_BOOLEAN", "String": "AGV_STRING"}
_C_CAUSALITIES = {"input": "AGV_INPUT", "parameter": "AGV_PARAMETER", "output": "AGV_OUTPUT"}


def tracker_variables() -> tuple[VariableSpec, ...]:
    """AGVTracker's interface: the native tracker has exactly these variables, in this order."""
    variables = TRACKER.variables
    names = tuple(v.name for v in variables)
    if names != INPUTS + PARAMETERS + OUTPUTS:
        raise RuntimeError(f"the tracker's variables are not inputs, parameters, outputs: {names}")
    return variables


def _uuid(identifier: str, signature: str) -> str:
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"agvfmu:{identifier}:" + signature)) + "}"


def guid(program: Program | None = None, variables: tuple[VariableSpec, ...] | None = None) -> str:
    """The native tracker's GUID: a hash of its variables (every declared field) and equations.

    It changes exactly when the interface or the traced program changes, never with the
    formatting of the C or the version of any tool.
    """
    program = program or trace_tracker()
    declared = "\n".join(repr(v) for v in (variables or tracker_variables()))
    return _uuid("AGVTrackerNative", f"{declared}\n{program.canonical()}")


def model_guid(model: str, kernels: tuple[Kernel, ...]) -> str:
    """The GUID of the native plant or reference: its variables, kernels and constants, hashed."""
    identifier, interface = MODELS[model]
    declared = "\n".join(repr(v) for v in interface.variables) + repr(_CONSTANTS[model])
    return _uuid(identifier, declared + "\n" + "\n".join(k.canonical() for k in kernels))


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def generate_model_header(fmu_guid: str | None = None, model: str = "tracker") -> str:
    """The text of ``agv_<model>_model.h``: identifier, GUID and the variable table.

    One row per declared variable, in the interface's order (so the index is the value
    reference); ``AGV_VR_<name>`` names each value reference for the model's C.
    """
    identifier, interface = MODELS[model]
    if fmu_guid is None:
        fmu_guid = guid() if model == "tracker" else model_guid(model, _KERNELS[model]())
    rows, refs = [], []
    for vr, v in enumerate(interface.variables):
        if v.type == "String":
            start, text = "0.0", _c_string(str(v.start))
        else:
            start, text = ("0.0" if v.start is None else repr(float(v.start))), "NULL"
        kind, causality = _C_TYPES[v.type], _C_CAUSALITIES[v.causality]
        rows.append(f"    {{{_c_string(v.name)}, {kind}, {causality}, {start}, {text}}},")
        refs.append(f"#define AGV_VR_{v.name} {vr}")
    guard, declaration = f"AGV_{model.upper()}_MODEL_H", interface.model_identifier.upper()[3:]
    return f"""/* GENERATED by agvfmu.fmi.native.codegen from agvfmu.fmi.interface.{declaration}.
 * Do not edit: regenerate with  python -m agvfmu.fmi.native.codegen
 * Value references: the index in AGV_VARIABLES + AGV_FIRST_VR (1); FMI 3.0 time is 0.
 */
#ifndef {guard}
#define {guard}

#include "agv_layer.h"

#define AGV_MODEL_IDENTIFIER "{identifier}"
#define AGV_GUID "{fmu_guid}"
#define AGV_N_VARIABLES {len(interface.variables)}
{chr(10).join(refs)}

static const AgvVariable AGV_VARIABLES[AGV_N_VARIABLES] = {{
{chr(10).join(rows)}
}};

#endif
"""


def generate_fmi3_stubs(function_types: Path = FMI3_FUNCTION_TYPES) -> str:
    """Every other function of the FMI 3.0 interface, each refusing with fmi3Error.

    Read from the vendored ``fmi3FunctionTypes.h`` (one ``typedef ... fmi3XTYPE(...);`` per
    function), so the stubs change only when agvfmu's copy of the standard's header does.
    ``agv_unsupported`` (in ``fmi3.c``) logs the call's name and returns fmi3Error.
    """
    header = function_types.read_text(encoding="utf-8")
    lines = [
        "/* GENERATED by agvfmu.fmi.native.codegen from the FMI 3.0 function types: the functions",
        " * the native FMUs do not offer. Do not edit. */",
        "#ifndef AGV_FMI3_UNSUPPORTED_H",
        "#define AGV_FMI3_UNSUPPORTED_H",
        "",
    ]
    for returns, name, parameters in re.findall(
        r"typedef\s+([\w\s\*]+?)\s*fmi3(\w+)TYPE\s*\((.*?)\);", header, re.S
    ):
        if name in _IMPLEMENTED_FMI3:
            continue
        params = " ".join(parameters.split())
        names = (
            [p.split()[-1].lstrip("*").split("[")[0] for p in params.split(",")] if params != "void" else []
        )
        lines.append(f"{returns} fmi3{name}({params}) {{")
        lines += [f"    (void){n};" for n in names if n != "instance"]
        if returns == "fmi3Status":
            first = names[0] if names else ""
            argument = "instance" if first == "instance" else "NULL"
            lines.append(f'    return agv_unsupported({argument}, "fmi3{name}");')
        elif returns == "fmi3Instance":
            lines.append("    return NULL;")
        lines.append("}")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


_KERNELS: dict[str, Callable[[], tuple[Kernel, ...]]] = {
    "plant": plant_kernels,
    "reference": reference_kernels,
}


def generated_path(name: str) -> Path:
    """Where a generated file lives in the package."""
    return GENERATED / name


def generated_sources(equations: TrackerEquations | None = None) -> dict[Path, str]:
    """Every generated header (path in the package -> text); the tracker's for ``equations``."""
    program = trace_tracker(equations)
    files = {
        LAW_HEADER: generate_law_header(program),
        MODEL_HEADER: generate_model_header(guid(program)),
        FMI3_STUBS: generate_fmi3_stubs(),
    }
    for model, make in _KERNELS.items():
        kernels = make()
        files[GENERATED / f"agv_{model}_equations.h"] = generate_kernels_header(model, kernels)
        files[GENERATED / f"agv_{model}_model.h"] = generate_model_header(model_guid(model, kernels), model)
    return files


def write_generated() -> list[Path]:
    """Rewrite ``generated/`` from agvfmu's own core and interface; returns the paths."""
    written = []
    for path, text in generated_sources().items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def main() -> None:
    for path in write_generated():
        print(f"wrote {path}")


if __name__ == "__main__":  # pragma: no cover
    main()
