"""The tracer: agvfmu.core's own functions run on values that record what they compute.

The core writes each equation once, over the operations it is handed (or over :mod:`math`).
Called here on :class:`Traced` values instead of numbers, every arithmetic operation,
comparison and elementary function is recorded once, as one :class:`Node` of a straight-line
program (a node already recorded is reused, which removes common subexpressions), in the order
Python evaluated it. Two shapes come out:

* :class:`Program` (:func:`trace_tracker`): the tracker's equations without branches, the
  outputs and the stages they came from;
* :class:`Kernel` (:func:`trace_kernel`): a core function with branches, traced on every path
  it can take, as a decision tree whose every ``if`` on a traced comparison is a branch.

Printers turn either into code that performs the same IEEE operations in the same order as the
Python does on floats: :mod:`.codegen` prints C99 (the native FMUs), :mod:`agvfmu.onboard.lua`
prints Lua (the onboard script). Nothing here prints, so the printers cannot drift from each
other: they read one graph.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ...core.kinematics import saturation_equations, wheel_speeds
from ...core.law import error_equations, law_equations
from ..interface import TRACKER

__all__ = [
    "INPUTS", "PARAMETERS", "OUTPUTS", "COMPARISONS", "Node", "Traced", "SIN", "COS", "SQRT", "FABS",
    "WRAP", "select", "maximum", "TrackerEquations", "Program", "trace_tracker", "Leaf", "Branch",
    "Tree", "Kernel", "Namespace", "traced_call", "MATH", "retarget", "trace_kernel", "needed", "tree_roots",
]  # fmt: skip

INPUTS = TRACKER.inputs
PARAMETERS = TRACKER.parameters
OUTPUTS = TRACKER.outputs

COMPARISONS = {"gt", "lt", "ge", "le", "eq", "ne"}
"""The operations whose nodes are comparisons (``boolean``)."""


@dataclass(frozen=True)
class Node:
    """One value of the traced program.

    ``op`` is ``input`` (``args`` = (name,)), ``const`` (``args`` = (float.hex,)), an
    arithmetic operation or comparison (``add sub mul div neg gt lt ge le eq ne and``), a call
    (``sin cos sqrt fabs exp copysign wrap``) or ``select`` (condition, if true, if false); the
    other nodes' ``args`` are indices of earlier nodes. ``boolean`` nodes are comparisons (a C
    ``int``, 0 or 1). ``eq`` and ``ne`` occur only in kernels traced with ``equality=True``.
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
    equality: bool = False
    """Whether ``==`` and ``!=`` are traced (comparisons of exact values the core makes, such as
    ``v != 0.0``); refused otherwise, so the law cannot come to depend on one unnoticed."""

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
            boolean = op in COMPARISONS
        return self.record(Node(op, tuple(v.position for v in values), boolean))


class Traced:
    """A value inside the traced equations: its operations are recorded, never computed.

    It has no truth value (an ``if`` on it would silently pick one branch: the equations must
    use the ``select`` they are handed), unless :func:`trace_kernel` traces every branch; and no
    ``==`` (floats are not compared for equality) unless the trace allows it (``equality``).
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

    def __and__(self, other: Traced | bool) -> Traced | bool:
        if isinstance(other, bool):  # a condition the tracer decided: True & c is c, False & c is False
            return self if other else False
        return self._op("and", other)

    def __rand__(self, other: Traced | bool) -> Traced | bool:
        if isinstance(other, bool):
            return self if other else False
        return self._rop("and", other)

    def __abs__(self) -> Traced:
        return self._op("fabs")

    def __bool__(self) -> bool:
        decide = self.recorder.decide
        if decide is None:
            raise TypeError("a traced value has no truth value: the equations must use select, not if")
        return decide(self)

    def __eq__(self, other: object) -> Traced:  # type: ignore[override]
        return self._equality("eq", other)

    def __format__(self, spec: str) -> str:
        return "<traced>"  # the text of a message the traced code raises

    def __ne__(self, other: object) -> Traced:  # type: ignore[override]
        return self._equality("ne", other)

    def _equality(self, op: str, other: object) -> Traced:
        if not self.recorder.equality:
            raise TypeError("traced values are not compared for equality")
        if not isinstance(other, Traced | float | int) or isinstance(other, bool):
            raise TypeError(f"cannot trace == on {type(other).__name__}")
        return self._op(op, other)


def _call(name: str) -> Callable[[Traced], Traced]:
    def function(value: Traced) -> Traced:
        return value.recorder.apply(name, value)

    function.__name__ = name
    return function


SIN, COS, SQRT, FABS, WRAP = (_call(name) for name in ("sin", "cos", "sqrt", "fabs", "wrap"))


def select(condition: Traced, if_true: Traced | float, if_false: Traced | float) -> Traced:
    return condition.recorder.apply("select", condition, if_true, if_false)


def maximum(a: Traced, b: Traced) -> Traced:
    """Python's ``max(a, b)``: ``b`` if ``b > a`` else ``a`` (the first of equals, NaN as Python)."""
    return select(b > a, b, a)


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
    x_e, y_e = eq.error(x_r - x, y_r - y, WRAP(th), SIN, COS)
    theta_e = WRAP(th_r - th)
    starts.append(("law_equations", len(recorder.nodes)))
    v, omega, _ = eq.law(x_e, y_e, theta_e, v_r, w_r, dv_r, dw_r, k1, k2, k3, k4, SIN, COS, SQRT)
    starts.append(("wheel_speeds", len(recorder.nodes)))
    left, right = eq.wheels(v, omega, _Geometry(radius, track))
    starts.append(("saturation_equations", len(recorder.nodes)))
    left, right, saturated = eq.saturation(left, right, limit, FABS, maximum, select)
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


class Namespace:
    """A stand-in for ``self`` (or ``self.vehicle``): the attributes a core method reads."""

    def __init__(self, **attributes: Any) -> None:
        self.__dict__.update(attributes)

    def __getattr__(self, name: str) -> Any:
        raise AttributeError(name)


def traced_call(name: str, real: Callable[..., float]) -> Callable[..., Any]:
    def function(*args: Any) -> Any:
        traced = [a for a in args if isinstance(a, Traced)]
        if not traced:
            return real(*args)
        return traced[0].recorder.apply(name, *args)

    function.__name__ = name
    return function


def _scaled(factor: float, real: Callable[[float], float]) -> Callable[[Any], Any]:
    """``math.degrees`` or ``math.radians``: CPython multiplies by the one constant ``factor``."""

    def function(value: Any) -> Any:
        return value * factor if isinstance(value, Traced) else real(value)

    function.__name__ = real.__name__
    return function


MATH = Namespace(
    pi=math.pi, tau=math.tau, sin=traced_call("sin", math.sin), cos=traced_call("cos", math.cos),
    sqrt=traced_call("sqrt", math.sqrt), exp=traced_call("exp", math.exp),
    copysign=traced_call("copysign", math.copysign), fabs=traced_call("fabs", math.fabs),
    degrees=_scaled(180.0 / math.pi, math.degrees), radians=_scaled(math.pi / 180.0, math.radians),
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
        copy["math"] = MATH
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
    equality: bool = False,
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

    ``equality`` traces ``==`` and ``!=`` (as ``eq`` and ``ne`` nodes) for core code that makes
    such comparisons; without it they raise TypeError.
    """
    recorder = _Recorder(equality=equality)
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
            return tuple((c, v) for c, v in taken if not own & needed(nodes, (c,), set()))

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


def needed(nodes: Sequence[Node], roots: tuple[int, ...], stop: set[int]) -> set[int]:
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


def tree_roots(tree: Tree) -> tuple[int, ...]:
    if isinstance(tree, Leaf):
        return tree.outputs or ()
    return (tree.condition,) + tree_roots(tree.if_true) + tree_roots(tree.if_false)


def _check_closed(kernel: Kernel) -> None:
    stop = {i for _, i in kernel.parameters}
    reached = needed(kernel.nodes, tree_roots(kernel.tree), stop)
    loose = sorted(str(kernel.nodes[i].args[0]) for i in reached if kernel.nodes[i].op == "input")
    if loose:
        raise ValueError(f"{kernel.name} depends on {loose}, which are not its parameters")
