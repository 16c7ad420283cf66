"""Generate the native tracker's C from the one definition of the law.

The core writes each piece of the tracker once, over the operations it is handed:
error_equations and law_equations (agvfmu.core.law), wheel_speeds and saturation_equations
(agvfmu.core.kinematics). Here they are called on tracer values instead of numbers: every
arithmetic operation, comparison and elementary function a tracer meets is recorded once, as
one node of a straight-line program (a node already recorded is reused, which removes common
subexpressions). The program is printed as C99, one ``const`` temporary per node, in the
order Python evaluated it; so the C performs the same IEEE operations in the same order as the
Python law on floats, and gives the same numbers. The only primitives the C gets by hand are
the elementary functions of libm (``sin``, ``cos``, ``sqrt``, ``fabs``) and
``agv_wrap_angle``, the C twin of agvfmu.core.wrap_angle (floor modulo, as Python's ``%``), in
``agv_tracker_native.c``.

Nothing but agvfmu's own code decides the output: no computer-algebra package, no version
string. The GUID is a hash of the tracker's declared variables and of the traced program (its
operations, not its printing), so it changes exactly when the interface or the equations do.

``python -m agvfmu.fmi.native.codegen`` rewrites the files in ``generated/``; a test fails
when the files in the repository differ from what this module generates.
"""

from __future__ import annotations

import math
import re
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...core.kinematics import saturation_equations, wheel_speeds
from ...core.law import error_equations, law_equations
from ..interface import TRACKER, VariableSpec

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

INPUTS = TRACKER.inputs
PARAMETERS = TRACKER.parameters
OUTPUTS = TRACKER.outputs

LAW_HEADER = Path(__file__).resolve().parent / "generated" / "agv_tracker_law.h"
MODEL_HEADER = LAW_HEADER.parent / "agv_tracker_model.h"
FMI3_STUBS = LAW_HEADER.parent / "agv_fmi3_unsupported.h"
FMI3_FUNCTION_TYPES = Path(__file__).resolve().parents[1] / "include" / "fmi3" / "fmi3FunctionTypes.h"
"""The FMI 3.0 function types, vendored from the standard (see ``agvfmu/fmi/include``)."""

_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "gt": ">", "lt": "<", "ge": ">=", "le": "<="}
_CALLS = {"sin": "sin", "cos": "cos", "sqrt": "sqrt", "fabs": "fabs", "wrap": "agv_wrap_angle"}
_COMPARISONS = {"gt", "lt", "ge", "le"}


# -- the tracer ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Node:
    """One value of the traced program.

    ``op`` is ``input`` (``args`` = (name,)), ``const`` (``args`` = (float.hex,)), an
    arithmetic operation or comparison (``add sub mul div neg gt lt ge le and``), a call
    (``sin cos sqrt fabs wrap``) or ``select`` (condition, if true, if false); the other
    nodes' ``args`` are indices of earlier nodes. ``boolean`` nodes are C ``int`` (0 or 1).
    """

    op: str
    args: tuple[str | int, ...]
    boolean: bool = False


@dataclass
class _Recorder:
    """The nodes recorded so far, each once (hash-consing), in the order they were made."""

    nodes: list[Node] = field(default_factory=list)
    index: dict[Node, int] = field(default_factory=dict)

    def record(self, node: Node) -> Traced:
        if node not in self.index:
            self.index[node] = len(self.nodes)
            self.nodes.append(node)
        return Traced(self, self.index[node])

    def operand(self, value: Traced | float) -> Traced:
        if isinstance(value, Traced):
            if value.recorder is not self:
                raise ValueError("a traced value from another trace")
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"cannot trace an operation on {type(value).__name__} {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise ValueError(f"the equations use a non-finite constant {number!r}")
        return self.record(Node("const", (number.hex(),)))

    def apply(self, op: str, *operands: Traced | float) -> Traced:
        values = [self.operand(v) for v in operands]
        kinds = [self.nodes[v.position].boolean for v in values]
        if op == "and":
            if not all(kinds):
                raise TypeError("& is traced on comparisons only")
            boolean = True
        elif op == "select":
            if not kinds[0] or kinds[1] != kinds[2]:
                raise TypeError("select takes a comparison and two values of one kind")
            boolean = kinds[1]
        elif any(kinds):
            raise TypeError(f"{op} is not traced on a comparison")
        else:
            boolean = op in _COMPARISONS
        return self.record(Node(op, tuple(v.position for v in values), boolean))


class Traced:
    """A value inside the traced equations: its operations are recorded, never computed.

    It has no truth value (an ``if`` on it would silently pick one branch: the equations must
    use the ``select`` they are handed) and no ``==`` (floats are not compared for equality).
    """

    __slots__ = ("recorder", "position")
    __hash__ = None  # type: ignore[assignment]

    def __init__(self, recorder: _Recorder, position: int) -> None:
        self.recorder = recorder
        self.position = position

    def _op(self, op: str, *others: Traced | float) -> Traced:
        return self.recorder.apply(op, self, *others)

    def _rop(self, op: str, other: Traced | float) -> Traced:
        return self.recorder.apply(op, other, self)

    def __add__(self, other: Traced | float) -> Traced:
        return self._op("add", other)

    def __radd__(self, other: float) -> Traced:
        return self._rop("add", other)

    def __sub__(self, other: Traced | float) -> Traced:
        return self._op("sub", other)

    def __rsub__(self, other: float) -> Traced:
        return self._rop("sub", other)

    def __mul__(self, other: Traced | float) -> Traced:
        return self._op("mul", other)

    def __rmul__(self, other: float) -> Traced:
        return self._rop("mul", other)

    def __truediv__(self, other: Traced | float) -> Traced:
        return self._op("div", other)

    def __rtruediv__(self, other: float) -> Traced:
        return self._rop("div", other)

    def __neg__(self) -> Traced:
        return self._op("neg")

    def __gt__(self, other: Traced | float) -> Traced:
        return self._op("gt", other)

    def __lt__(self, other: Traced | float) -> Traced:
        return self._op("lt", other)

    def __ge__(self, other: Traced | float) -> Traced:
        return self._op("ge", other)

    def __le__(self, other: Traced | float) -> Traced:
        return self._op("le", other)

    def __and__(self, other: Traced) -> Traced:
        return self._op("and", other)

    def __rand__(self, other: Traced) -> Traced:
        return self._rop("and", other)

    def __bool__(self) -> bool:
        raise TypeError("a traced value has no truth value: the equations must use select, not if")

    def __eq__(self, other: object) -> bool:
        raise TypeError("traced values are not compared for equality")

    def __ne__(self, other: object) -> bool:
        raise TypeError("traced values are not compared for equality")


def _call(name: str) -> Callable[[Traced], Traced]:
    def function(value: Traced) -> Traced:
        return value.recorder.apply(name, value)

    function.__name__ = name
    return function


_SIN, _COS, _SQRT, _FABS, _WRAP = (_call(name) for name in ("sin", "cos", "sqrt", "fabs", "wrap"))


def _select(condition: Traced, if_true: Traced | float, if_false: Traced | float) -> Traced:
    return condition.recorder.apply("select", condition, if_true, if_false)


def _maximum(a: Traced, b: Traced) -> Traced:
    """Python's ``max(a, b)``: ``b`` if ``b > a`` else ``a`` (the first of equals, NaN as Python)."""
    return _select(b > a, b, a)


@dataclass(frozen=True)
class _Geometry:
    """What :func:`agvfmu.core.kinematics.wheel_speeds` reads of a Vehicle, traced."""

    wheel_radius: Traced
    track_width: Traced


# -- the tracker, traced ---------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerEquations:
    """The core functions the C is generated from (the defaults: agvfmu.core's own).

    Each is called exactly as :func:`agvfmu.core.track` calls it on floats, with tracer values
    and traced elementary functions in place of numbers and :mod:`math`.
    """

    error: Callable[..., Any] = error_equations
    law: Callable[..., Any] = law_equations
    wheels: Callable[..., Any] = wheel_speeds
    saturation: Callable[..., Any] = saturation_equations


@dataclass(frozen=True)
class Program:
    """The tracker as straight-line code: live nodes in evaluation order and the outputs.

    Attributes
    ----------
    nodes : tuple of Node
        Every node an output depends on, each once, in the order Python evaluated them.
    outputs : tuple of (str, int)
        Output name (a field of :class:`agvfmu.core.TrackerOutput`) and its node.
    stages : tuple of (str, int)
        The core function that made the nodes from this index on (for comments in the C).
    """

    nodes: tuple[Node, ...]
    outputs: tuple[tuple[str, int], ...]
    stages: tuple[tuple[str, int], ...]

    def canonical(self) -> str:
        """The program as text, one node a line: its content, independent of any C printing."""
        lines = [f"{i} {n.op} {' '.join(str(a) for a in n.args)}" for i, n in enumerate(self.nodes)]
        lines += [f"out {name} {node}" for name, node in self.outputs]
        return "\n".join(lines)


def trace_tracker(equations: TrackerEquations | None = None) -> Program:
    """Trace one tracker evaluation (error, law, wheel speeds, limit) into a :class:`Program`.

    The stages are joined as :func:`agvfmu.core.track` joins them: the position error is
    rotated by the wrapped heading, ``theta_e = wrap(theta_ref - theta)``, the law's (v, omega)
    give the wheel speeds, the limit scales them.
    """
    eq = equations or TrackerEquations()
    recorder = _Recorder()
    leaf = {name: recorder.record(Node("input", (name,))) for name in INPUTS + PARAMETERS}
    x_r, y_r, th_r, v_r, w_r, dv_r, dw_r, x, y, th = (leaf[n] for n in INPUTS)
    k1, k2, k3, k4, radius, track, limit = (leaf[n] for n in PARAMETERS)
    starts = [("error_equations, theta_e = wrap(theta_ref - theta)", len(recorder.nodes))]
    x_e, y_e = eq.error(x_r - x, y_r - y, _WRAP(th), _SIN, _COS)
    theta_e = _WRAP(th_r - th)
    starts.append(("law_equations", len(recorder.nodes)))
    v, omega, _ = eq.law(x_e, y_e, theta_e, v_r, w_r, dv_r, dw_r, k1, k2, k3, k4, _SIN, _COS, _SQRT)
    starts.append(("wheel_speeds", len(recorder.nodes)))
    left, right = eq.wheels(v, omega, _Geometry(radius, track))
    starts.append(("saturation_equations", len(recorder.nodes)))
    left, right, saturated = eq.saturation(left, right, limit, _FABS, _maximum, _select)
    values = (left, right, v, omega, x_e, y_e, theta_e, saturated)
    outputs = tuple(
        (name, recorder.operand(value).position) for name, value in zip(OUTPUTS, values, strict=True)
    )
    if not recorder.nodes[outputs[-1][1]].boolean or any(recorder.nodes[i].boolean for _, i in outputs[:-1]):
        raise TypeError("the tracker's Real outputs must be numbers and 'saturated' a comparison")
    return _live(recorder.nodes, outputs, starts)


def _live(nodes: list[Node], outputs: tuple[tuple[str, int], ...], starts: list[tuple[str, int]]) -> Program:
    """Keep the nodes an output depends on (and every input, in order), renumbered."""
    needed = {i for i, n in enumerate(nodes) if n.op == "input"}
    pending = [i for _, i in outputs]
    while pending:
        i = pending.pop()
        if i not in needed:
            needed.add(i)
            if nodes[i].op != "const":
                pending += [a for a in nodes[i].args if isinstance(a, int)]
    kept = sorted(needed)
    number = {old: new for new, old in enumerate(kept)}
    renumbered = tuple(
        n if n.op in ("input", "const") else Node(n.op, tuple(number[int(a)] for a in n.args), n.boolean)
        for n in (nodes[i] for i in kept)
    )
    stages = tuple((name, sum(1 for i in kept if i < start)) for name, start in starts)
    return Program(renumbered, tuple((name, number[i]) for name, i in outputs), stages)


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
        return f"{_CALLS[node.op]}({a[0]})"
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

/* wrap to (-pi, pi]: the C twin of agvfmu.core.wrap_angle (Python's floor modulo) */
static double agv_wrap_angle(double angle);

static void agv_tracker_equations(const double in[{len(INPUTS)}], const double p[{len(PARAMETERS)}],
                                  AgvTrackerOutput *out) {{
{inputs}{parameters}{chr(10).join(body)}
}}

#endif
"""


# -- the variable table, the GUID and the rest of the FMI 3.0 interface ----------------------

_IMPLEMENTED_FMI3 = {
    "GetVersion", "InstantiateCoSimulation", "FreeInstance", "SetDebugLogging",
    "EnterInitializationMode", "ExitInitializationMode", "Terminate", "Reset", "GetFloat64",
    "SetFloat64", "GetBoolean", "GetFMUState", "SetFMUState", "FreeFMUState",
    "SerializedFMUStateSize", "SerializeFMUState", "DeserializeFMUState", "EnterStepMode", "DoStep",
}  # fmt: skip


def tracker_variables() -> tuple[VariableSpec, ...]:
    """AGVTracker's interface: the native tracker has exactly these variables, in this order."""
    variables = TRACKER.variables
    names = tuple(v.name for v in variables)
    if names != INPUTS + PARAMETERS + OUTPUTS:
        raise RuntimeError(f"the tracker's variables are not inputs, parameters, outputs: {names}")
    return variables


def guid(program: Program | None = None, variables: tuple[VariableSpec, ...] | None = None) -> str:
    """The FMU's GUID: a hash of its variables (every declared field) and its equations.

    It changes exactly when the interface or the traced program changes, never with the
    formatting of the C or the version of any tool.
    """
    program = program or trace_tracker()
    declared = "\n".join(repr(v) for v in (variables or tracker_variables()))
    signature = f"{declared}\n{program.canonical()}"
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "agvfmu:AGVTrackerNative:" + signature)) + "}"


def generate_model_header(fmu_guid: str | None = None) -> str:
    """The text of ``agv_tracker_model.h``: value references, names, starts, parameter rules."""
    variables = tracker_variables()
    n_in, n_par, n_out = len(INPUTS), len(PARAMETERS), len(OUTPUTS) - 1
    names = ", ".join(f'"{v.name}"' for v in variables)
    starts = ", ".join(repr(float(v.start)) for v in variables[: n_in + n_par])
    positive = ", ".join("1" if (v.min or 0.0) > 0.0 else "0" for v in variables[n_in : n_in + n_par])
    return f"""/* GENERATED by agvfmu.fmi.native.codegen from agvfmu.fmi.interface.TRACKER.
 * Do not edit: regenerate with  python -m agvfmu.fmi.native.codegen
 * Value references: inputs 0..{n_in - 1}, parameters {n_in}..{n_in + n_par - 1},
 * Real outputs {n_in + n_par}..{n_in + n_par + n_out - 1}, saturated {n_in + n_par + n_out},
 * FMI 3.0 time {n_in + n_par + n_out + 1}.
 */
#ifndef AGV_TRACKER_MODEL_H
#define AGV_TRACKER_MODEL_H

#define AGV_GUID "{fmu_guid or guid()}"
#define AGV_N_INPUTS {n_in}
#define AGV_N_PARAMETERS {n_par}
#define AGV_FIRST_PARAMETER {n_in}
#define AGV_N_SETTABLE {n_in + n_par}
#define AGV_FIRST_OUTPUT {n_in + n_par}
#define AGV_N_REAL_OUTPUTS {n_out}
#define AGV_N_VALUES {n_in + n_par + n_out}
#define AGV_VR_SATURATED {n_in + n_par + n_out}
#define AGV_VR_TIME {n_in + n_par + n_out + 1}

static const char *const AGV_NAMES[{len(variables)}] = {{{names}}};
static const double AGV_STARTS[{n_in + n_par}] = {{{starts}}};
/* 1: must be > 0, 0: must be >= 0 (and finite), from the declared minimum */
static const int AGV_PARAMETER_POSITIVE[{n_par}] = {{{positive}}};

#endif
"""


def generate_fmi3_stubs(function_types: Path = FMI3_FUNCTION_TYPES) -> str:
    """Every other function of the FMI 3.0 interface, each refusing with fmi3Error.

    Read from the vendored ``fmi3FunctionTypes.h`` (one ``typedef ... fmi3XTYPE(...);`` per
    function), so the stubs change only when agvfmu's copy of the standard's header does.
    """
    header = function_types.read_text(encoding="utf-8")
    lines = [
        "/* GENERATED by agvfmu.fmi.native.codegen from the FMI 3.0 function types: the functions",
        " * AGVTrackerNative does not offer. Do not edit. */",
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
        lines.append(f"{returns} fmi3{name}({params}) {{")
        if returns == "fmi3Status":
            first = params.split(",")[0].split()[-1] if params and params != "void" else ""
            if first == "instance":
                lines.append(
                    f'    agv_log((Instance *)instance, AGV_ERROR, "logStatusError", '
                    f'"AGVTrackerNative: fmi3{name} is not supported");'
                )
            lines.append("    return fmi3Error;")
        elif returns == "fmi3Instance":
            lines.append("    return NULL;")
        lines.append("}")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def generated_sources(equations: TrackerEquations | None = None) -> dict[Path, str]:
    """The three generated headers (path in the package -> text) for the given equations."""
    program = trace_tracker(equations)
    return {
        LAW_HEADER: generate_law_header(program),
        MODEL_HEADER: generate_model_header(guid(program)),
        FMI3_STUBS: generate_fmi3_stubs(),
    }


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
