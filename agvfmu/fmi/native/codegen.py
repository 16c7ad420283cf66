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
``agv_math.h``.

Nothing but agvfmu's own code decides the output: no computer-algebra package, no version
string. The GUID is a hash of the tracker's declared variables and of the traced program (its
operations, not its printing), so it changes exactly when the interface or the equations do.

``python -m agvfmu.fmi.native.codegen`` rewrites the files in ``generated/``; a test fails
when the files in the repository differ from what this module generates.
"""

from __future__ import annotations

import math
import re
import types
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...core.kinematics import body_velocity, saturation_equations, wheel_speeds
from ...core.law import ReferenceSample, error_equations, law_equations
from ...core.plant import DEAD_TIME_TOLERANCE, DiffDrivePlant, wheel_response
from ...core.trajectory import Arc, ConstantCurvature, Line, Route
from ..interface import PLANT, REFERENCE, TRACKER, FmuInterface, VariableSpec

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
_CALLS = {
    "sin": "sin", "cos": "cos", "sqrt": "sqrt", "fabs": "fabs", "exp": "exp", "copysign": "copysign",
    "wrap": "agv_wrap_angle",
}  # fmt: skip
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
    decide: Callable[[Traced], bool] | None = None
    """How an ``if`` on a traced comparison goes (None: refused; see :func:`trace_kernel`)."""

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

    def __abs__(self) -> Traced:
        return self._op("fabs")

    def __bool__(self) -> bool:
        decide = self.recorder.decide
        if decide is None:
            raise TypeError("a traced value has no truth value: the equations must use select, not if")
        return decide(self)

    def __eq__(self, other: object) -> bool:
        raise TypeError("traced values are not compared for equality")

    def __format__(self, spec: str) -> str:
        return "<traced>"  # the text of a message the traced code raises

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


# -- kernels: core functions with branches, traced on every path -----------------------------


@dataclass(frozen=True)
class Leaf:
    """The end of one path: the node of each output (None: the path raised, it is unreachable)."""

    outputs: tuple[int, ...] | None


@dataclass(frozen=True)
class Branch:
    """An ``if`` the traced Python took on a comparison: the tree for each outcome."""

    condition: int
    if_true: Tree
    if_false: Tree


Tree = Leaf | Branch


@dataclass(frozen=True)
class Kernel:
    """One core function as a C function: its parameters, outputs and decision tree.

    Attributes
    ----------
    name : str
        The C function's name.
    source : str
        The core function it was traced from (for the comment in the C).
    parameters : tuple of (str, int)
        C parameter name and the node it stands for (an input, or a node where a loop was cut).
    outputs : tuple of str
        Names of the output pointers, in order.
    tree : Leaf or Branch
        The paths: every ``if`` of the Python on a traced comparison becomes a C ``if``.
    nodes : tuple of Node
        Every node recorded on any path (the tree's indices point here).
    """

    name: str
    source: str
    parameters: tuple[tuple[str, int], ...]
    outputs: tuple[str, ...]
    tree: Tree
    nodes: tuple[Node, ...]

    def canonical(self) -> str:
        """The kernel's content as text (its nodes and tree), independent of any C printing."""
        lines = [f"kernel {self.name} {self.parameters} {self.outputs}"]
        lines += [f"{i} {n.op} {' '.join(str(a) for a in n.args)}" for i, n in enumerate(self.nodes)]
        return "\n".join(lines + [repr(self.tree)])


class _Namespace:
    """A stand-in for ``self`` (or ``self.vehicle``): the attributes a core method reads."""

    def __init__(self, **attributes: Any) -> None:
        self.__dict__.update(attributes)

    def __getattr__(self, name: str) -> Any:
        raise AttributeError(name)


def _traced_call(name: str, real: Callable[..., float]) -> Callable[..., Any]:
    def function(*args: Any) -> Any:
        traced = [a for a in args if isinstance(a, Traced)]
        if not traced:
            return real(*args)
        return traced[0].recorder.apply(name, *args)

    function.__name__ = name
    return function


_MATH = _Namespace(
    pi=math.pi, tau=math.tau, sin=_traced_call("sin", math.sin), cos=_traced_call("cos", math.cos),
    sqrt=_traced_call("sqrt", math.sqrt), exp=_traced_call("exp", math.exp),
    copysign=_traced_call("copysign", math.copysign), fabs=_traced_call("fabs", math.fabs),
)  # fmt: skip
"""What ``math.`` means inside a traced core function: the same functions, recorded."""


def retarget(function: Callable[..., Any], **overrides: Any) -> Callable[..., Any]:
    """``function`` with ``math`` (and what ``overrides`` names) traced, in its own module and in
    every core function it calls: the core's code, run as written, on tracer values."""
    memo: dict[int, dict[str, Any]] = {}

    def patched(scope: dict[str, Any]) -> dict[str, Any]:
        if id(scope) in memo:
            return memo[id(scope)]
        copy = dict(scope)
        memo[id(scope)] = copy
        copy["math"] = _MATH
        for name, value in scope.items():
            if isinstance(value, types.FunctionType) and value.__module__.startswith("agvfmu.core"):
                copy[name] = _rebind(value, patched(value.__globals__))
        copy.update(overrides)
        return copy

    return _rebind(function, patched(function.__globals__))


def _rebind(function: Any, scope: dict[str, Any]) -> types.FunctionType:
    new = types.FunctionType(
        function.__code__, scope, function.__name__, function.__defaults__, function.__closure__
    )
    new.__kwdefaults__ = function.__kwdefaults__
    return new


def trace_kernel(
    name: str,
    source: str,
    inputs: tuple[str, ...],
    outputs: tuple[str, ...],
    run: Callable[[dict[str, Traced]], Any],
    cut: Callable[[Any], tuple[dict[str, Any], tuple[Any, ...]]] | None = None,
    loop_inputs: tuple[str, ...] = (),
) -> Kernel:
    """Trace ``run`` (which calls core code on the traced inputs) on every path it can take.

    Each ``if`` on a traced comparison is a decision: the first run takes every decision as
    True, and each later run flips the last decision not yet explored, until all paths have
    run (a comparison met twice on one path is decided once). A path that raises ValueError
    (the core's validation, which the C checks by hand before) is unreachable.

    ``cut`` turns what ``run`` returned into (parameter name -> value, outputs): a kernel of
    one loop iteration, whose parameters are the values the previous iteration left. Only
    decisions on ``loop_inputs`` (that iteration's own inputs) are kept; every other one is
    taken as on the first path that did not raise.
    """
    recorder = _Recorder()
    leaves = {n: recorder.record(Node("input", (n,))) for n in inputs}
    raw: list[tuple[tuple[tuple[int, bool], ...], Any]] = []
    pending: list[tuple[bool, ...]] = [()]
    while pending:
        prefix = pending.pop()
        taken: list[tuple[int, bool]] = []

        def decide(
            value: Traced, prefix: tuple[bool, ...] = prefix, taken: list[tuple[int, bool]] = taken
        ) -> bool:
            if not recorder.nodes[value.position].boolean:
                raise TypeError("an if on a traced number (not a comparison)")
            for position, choice in taken:
                if position == value.position:
                    return choice
            i = len(taken)
            choice = prefix[i] if i < len(prefix) else True
            if i >= len(prefix):
                pending.append(tuple(c for _, c in taken) + (False,))
            taken.append((value.position, choice))
            return choice

        recorder.decide = decide
        try:
            result = run(leaves)
            raw.append((tuple(taken), result))
        except ValueError:
            raw.append((tuple(taken), None))
        finally:
            recorder.decide = None
    nodes = recorder.nodes
    kept = [i for i, (_, result) in enumerate(raw) if result is not None]
    if not kept:
        raise ValueError(f"{name}: every path raised")
    if loop_inputs:
        own = {i for i, n in enumerate(nodes) if n.op == "input" and n.args[0] in loop_inputs}

        def others(taken: tuple[tuple[int, bool], ...]) -> tuple[tuple[int, bool], ...]:
            return tuple((c, v) for c, v in taken if not own & _needed(nodes, (c,), set()))

        first = others(raw[kept[0]][0])
        kept = [i for i in kept if others(raw[i][0]) == first]
    parameters: tuple[tuple[str, int], ...] | None = None
    paths: list[tuple[tuple[tuple[int, bool], ...], tuple[int, ...] | None]] = []
    for i, (decisions, result) in enumerate(raw):
        if i not in kept:
            paths.append((decisions, None))
            continue
        named: dict[str, Any] = dict(leaves)
        if cut is not None:
            named, result = cut(result)
        found = tuple((n, recorder.operand(v).position) for n, v in named.items())
        if parameters is not None and found != parameters:
            raise ValueError(f"{name}: the paths do not share their parameters")
        parameters = found
        values = tuple(recorder.operand(v).position for v in result)
        if any(nodes[j].boolean for j in values):
            raise TypeError(f"{name}: an output is a comparison")
        paths.append((decisions, values))
    assert parameters is not None
    kernel = Kernel(name, source, parameters, outputs, _tree(paths, 0), tuple(nodes))
    _check_closed(kernel)
    return kernel


def _tree(paths: list[tuple[tuple[tuple[int, bool], ...], tuple[int, ...] | None]], depth: int) -> Tree:
    if len(paths) == 1 and len(paths[0][0]) == depth:
        return Leaf(paths[0][1])
    conditions = {p[0][depth][0] for p in paths}
    if len(conditions) != 1:
        raise ValueError("the traced function is not deterministic")
    true = [p for p in paths if p[0][depth][1]]
    false = [p for p in paths if not p[0][depth][1]]
    if_true = _tree(true, depth + 1) if true else Leaf(None)
    if_false = _tree(false, depth + 1) if false else Leaf(None)
    if isinstance(if_true, Leaf) and if_true.outputs is None:
        return if_false
    if isinstance(if_false, Leaf) and if_false.outputs is None:
        return if_true
    return Branch(conditions.pop(), if_true, if_false)


def _needed(nodes: Sequence[Node], roots: tuple[int, ...], stop: set[int]) -> set[int]:
    """The nodes ``roots`` depend on (themselves included), not looking behind ``stop``."""
    needed: set[int] = set()
    pending = list(roots)
    while pending:
        i = pending.pop()
        if i in needed or i in stop:
            continue
        needed.add(i)
        node = nodes[i]
        if node.op not in ("input", "const"):
            pending += [int(a) for a in node.args]
    return needed


def _roots(tree: Tree) -> tuple[int, ...]:
    if isinstance(tree, Leaf):
        return tree.outputs or ()
    return (tree.condition,) + _roots(tree.if_true) + _roots(tree.if_false)


def _check_closed(kernel: Kernel) -> None:
    stop = {i for _, i in kernel.parameters}
    reached = _needed(kernel.nodes, _roots(kernel.tree), stop)
    loose = sorted(str(kernel.nodes[i].args[0]) for i in reached if kernel.nodes[i].op == "input")
    if loose:
        raise ValueError(f"{kernel.name} depends on {loose}, which are not its parameters")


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
        i for i in _needed(kernel.nodes, roots, stop) if kernel.nodes[i].op not in ("input", "const")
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
        vehicle = _Namespace(wheel_radius=v["wheel_radius"], track_width=v["track_width"])
        plant = _Namespace(x=v["x"], y=v["y"], theta=v["theta"], vehicle=vehicle)
        move(plant, v["left"], v["right"], v["dt"])
        return plant.x, plant.y, plant.theta

    def run_response(v: dict[str, Traced]) -> Any:
        exp, copysign = _MATH.exp, _MATH.copysign
        args = (v["w"], v["target"], v["dt"], v["lag"], v["accel"])
        return wheel_response(*args, exp, copysign, _select, some_lag=True, some_accel=True)

    def vehicle(v: dict[str, Traced]) -> _Namespace:
        return _Namespace(wheel_radius=v["wheel_radius"], track_width=v["track_width"])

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
            ("left_out", "right_out"), lambda v: wheel_speeds(v["v"], v["omega"], vehicle(v)),  # type: ignore[arg-type]
        ),
        trace_kernel(
            "agv_body_velocity", "agvfmu.core.kinematics.body_velocity", ("left", "right") + geometry,
            ("v_out", "omega_out"), lambda v: body_velocity(v["left"], v["right"], vehicle(v)),  # type: ignore[arg-type]
        ),
    )  # fmt: skip


_SAMPLE = tuple(f"{n}_out" for n in ReferenceSample._fields)


def _reference_kernels() -> tuple[Kernel, ...]:
    constant = retarget(ConstantCurvature.sample)
    progress = retarget(Route.progress)
    sample = retarget(Route.sample, bisect=_Namespace(bisect_right=lambda starts, s: 1))
    setup = retarget(Route.__post_init__, check_finite=lambda owner, name, value: value)

    def run_constant(v: dict[str, Traced]) -> Any:
        names = ("x0", "y0", "theta0", "v", "omega", "t0")
        return tuple(constant(_Namespace(**{n: v[n] for n in names}), v["t"]))

    def run_progress(v: dict[str, Traced]) -> Any:
        names = ("cruise_speed", "ramp_time", "t0", "duration", "length")
        return progress(_Namespace(**{n: v[n] for n in names}), v["t"])

    def run_sample(v: dict[str, Traced]) -> Any:
        route = _Namespace(
            progress=lambda t: (v["s"], v["v"], v["dv"]), segments=(None,),
            _starts=((v["seg_x"], v["seg_y"], v["seg_theta"], v["seg_kappa"]),), _s_starts=(v["seg_s"],),
        )  # fmt: skip
        return tuple(sample(route, 0.0))

    def run_setup(v: dict[str, Traced]) -> Any:
        segments = tuple(_Namespace(length=v[f"length{i}"], curvature=v[f"curvature{i}"]) for i in range(3))
        route = _Namespace(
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
        arc = _Namespace(radius=v["radius"], angle=v["angle"])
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
            ("duration_out",), lambda v: (retarget(Route.duration.fget)(_Namespace(**v)),),  # type: ignore[attr-defined]
        ),
        trace_kernel(
            "agv_arc_segment", "agvfmu.core.Arc.length and Arc.curvature", ("radius", "angle"),
            ("length_out", "curvature_out"), run_arc,
        ),
        trace_kernel(
            "agv_line_segment", "agvfmu.core.Line.length and Line.curvature", ("length",),
            ("length_out", "curvature_out"),
            lambda v: (v["length"], retarget(Line.curvature.fget)(_Namespace(length=v["length"]))),  # type: ignore[attr-defined]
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
