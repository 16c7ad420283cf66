"""The Lua printer: traced programs and kernels (:mod:`agvfmu.fmi.native.trace`) as Lua functions.

The C printer's twin (:mod:`agvfmu.fmi.native.codegen`): it reads the same graph and prints one
``local`` per node, in the order Python evaluated it, so Lua performs the same operations in
the same order as the Python does on floats (bit for bit in double precision, as the tests
check with a Lua interpreter). A kernel's decision tree becomes ``if ... else ... end`` and its
outputs the function's return values.

ArduPilot's Lua is 5.3 built with 32-bit floats and integers (``LUA_32BITS``); the text uses
only what Lua 5.3 and 5.4 share. Every constant is printed with a decimal point or an exponent
(``2.0``, ``1e-09``), so it is a float in both (an integer constant would make ``//`` and
overflow integer arithmetic); a ``select`` of numbers is ``(c and a or b)`` (a number is never
false), one of comparisons is ``((c and a) or (not c and b))``. The elementary functions are the
script's locals ``sin cos sqrt abs exp`` (math's) and ``copysign``, ``wrap`` (written once in
the script: Python's ``math.copysign`` and :func:`agvfmu.core.wrap_angle`, floor modulo as
Python's ``%`` and Lua's).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..fmi.native.trace import Kernel, Leaf, Node, Program, Tree, needed

__all__ = ["lua_program", "lua_kernel", "LUA_KEYWORDS", "MAX_LOCALS", "lua_number"]

LUA_KEYWORDS = frozenset(
    "and break do else elseif end false for function goto if in local nil not or repeat return then "
    "true until while".split()
)

MAX_LOCALS = 90
"""ArduPilot's Lua allows 100 active locals in a function (LUAI_MAXVARS; stock Lua 200): a traced
function that needs more is refused. Temporaries share locals once no later code reads them."""

_BINARY = {
    "add": "+", "sub": "-", "mul": "*", "div": "/", "gt": ">", "lt": "<", "ge": ">=", "le": "<=",
    "eq": "==", "ne": "~=", "and": "and",
}  # fmt: skip
_CALLS = {
    "sin": "sin", "cos": "cos", "sqrt": "sqrt", "fabs": "abs", "exp": "exp", "copysign": "copysign",
    "wrap": "wrap",
}  # fmt: skip


def lua_number(value: float) -> str:
    """A float as a Lua float literal that reads back as the same double (``repr``: shortest)."""
    text = repr(float(value))
    if text in ("inf", "-inf", "nan"):
        raise ValueError(f"no Lua literal for {text}")
    if not any(c in text for c in ".eE"):
        text += ".0"
    return f"({text})" if text.startswith("-") else text


def _constant(node: Node) -> str:
    return lua_number(float.fromhex(str(node.args[0])))


def _expression(node: Node, names: Sequence[str], nodes: Sequence[Node]) -> str:
    a = [names[int(i)] for i in node.args]
    if node.op in _BINARY:
        return f"{a[0]} {_BINARY[node.op]} {a[1]}"
    if node.op == "neg":
        return f"-{a[0]}"
    if node.op == "select":
        if node.boolean:
            return f"(({a[0]} and {a[1]}) or (not {a[0]} and {a[2]}))"
        return f"({a[0]} and {a[1]} or {a[2]})"
    if node.op in _CALLS:
        return f"{_CALLS[node.op]}({', '.join(a)})"
    raise ValueError(f"no Lua for the operation {node.op!r}")


def _check_name(name: str) -> str:
    if name in LUA_KEYWORDS or not name.isidentifier() or name.startswith("_"):
        raise ValueError(f"{name!r} cannot be a Lua parameter name")
    return name


# -- the code of a tree, with its temporaries in as few locals as they need -------------------


@dataclass
class _Part:
    """The code of one (sub)tree: the nodes it computes, in order, then its outputs or a branch."""

    fresh: list[int]
    outputs: tuple[int, ...] | None = None
    condition: int | None = None
    branches: tuple[_Part, _Part] | None = None

    def reads(self, nodes: Sequence[Node]) -> set[int]:
        """The nodes computed outside this part that its code reads."""
        read = {int(a) for i in self.fresh for a in nodes[i].args if nodes[i].op not in ("input", "const")}
        if self.outputs is not None:
            read |= set(self.outputs)
        if self.condition is not None:
            read.add(self.condition)
        for branch in self.branches or ():
            read |= branch.reads(nodes)
        return read - set(self.fresh)


def _part(nodes: Sequence[Node], tree: Tree, stop: set[int], done: set[int]) -> _Part:
    roots = (tree.outputs or ()) if isinstance(tree, Leaf) else (tree.condition,)
    fresh = sorted(i for i in needed(nodes, roots, stop | done) if nodes[i].op not in ("input", "const"))
    if isinstance(tree, Leaf):
        assert tree.outputs is not None
        return _Part(fresh, outputs=tree.outputs)
    inner = done | set(fresh)
    branches = (_part(nodes, tree.if_true, stop, inner), _part(nodes, tree.if_false, stop, inner))
    return _Part(fresh, condition=tree.condition, branches=branches)


class _Slots:
    """Temporaries in reused locals ``_1 .. _K``: a slot is free once no later code reads its node."""

    def __init__(self) -> None:
        self.count = 0

    def emit(
        self, part: _Part, nodes: Sequence[Node], fixed: dict[int, str], held: dict[int, str],
        free: list[str], indent: str,
    ) -> list[str]:  # fmt: skip
        held, free = dict(held), list(free)
        after = part.outputs if part.outputs is not None else ()
        tail: set[int] = set(after)
        if part.condition is not None:
            tail.add(part.condition)
        for branch in part.branches or ():
            tail |= branch.reads(nodes)
        lines = []
        for p, i in enumerate(part.fresh):
            future = set(tail)
            for j in part.fresh[p + 1 :]:
                future |= {int(a) for a in nodes[j].args}
            names = {**fixed, **held}
            expression = _expression(nodes[i], [names.get(k, "") for k in range(i)], nodes)
            for node in [n for n in held if n not in future]:
                free.append(held.pop(node))
            slot = free.pop() if free else self._new()
            held[i] = slot
            lines.append(f"{indent}{slot} = {expression}")
        names = {**fixed, **held}
        if part.outputs is not None:
            return lines + [f"{indent}return " + ", ".join(names[i] for i in part.outputs)]
        assert part.condition is not None and part.branches is not None
        lines.append(f"{indent}if {names[part.condition]} then")
        for k, branch in enumerate(part.branches):
            if k:
                lines.append(f"{indent}else")
            reads = branch.reads(nodes)
            keep = {n: s for n, s in held.items() if n in reads}
            spare = free + [s for n, s in held.items() if n not in reads]
            lines += self.emit(branch, nodes, fixed, keep, spare, indent + "  ")
        return lines + [f"{indent}end"]

    def _new(self) -> str:
        self.count += 1
        return f"_{self.count}"


def _function(
    name: str, comment: str, parameters: Sequence[str], nodes: Sequence[Node], tree: Tree,
    fixed: dict[int, str],
) -> str:  # fmt: skip
    stop = set(fixed)
    slots = _Slots()
    body = slots.emit(_part(nodes, tree, stop, set()), nodes, fixed, {}, [], "  ")
    if slots.count + len(parameters) > MAX_LOCALS:
        raise ValueError(f"{name}: {slots.count + len(parameters)} locals, more than a Lua function may have")
    declare = [f"  local {', '.join(f'_{k}' for k in range(1, slots.count + 1))}"] if slots.count else []
    head = f"-- {comment}\n" if comment else ""
    return head + f"local function {name}({', '.join(parameters)})\n" + "\n".join(declare + body) + "\nend\n"


def _fixed_names(nodes: Sequence[Node], parameters: dict[int, str]) -> dict[int, str]:
    """Parameters by name and constants as literals: the values no slot holds."""
    fixed = {i: _check_name(n) for i, n in parameters.items()}
    for i, node in enumerate(nodes):
        if node.op == "const" and i not in fixed:
            fixed[i] = _constant(node)
    return fixed


def lua_program(program: Program, name: str, parameters: Sequence[str], comment: str = "") -> str:
    """A straight-line :class:`Program` as ``local function NAME(parameters...)``.

    ``parameters`` are the program's input names in the order of the Lua function's parameters;
    the function returns the program's outputs in their order (a comparison as a boolean).
    """
    inputs = {str(n.args[0]): i for i, n in enumerate(program.nodes) if n.op == "input"}
    if set(parameters) != set(inputs):
        raise ValueError(
            f"{name}: parameters {sorted(parameters)} are not the program's inputs {sorted(inputs)}"
        )
    fixed = _fixed_names(program.nodes, {inputs[n]: n for n in parameters})
    tree = Leaf(tuple(i for _, i in program.outputs))
    return _function(name, comment, parameters, program.nodes, tree, fixed)


def lua_kernel(kernel: Kernel, name: str | None = None) -> str:
    """A :class:`Kernel` as ``local function NAME(parameters...)`` returning its outputs."""
    fixed = _fixed_names(kernel.nodes, {i: n for n, i in kernel.parameters})
    parameters = [n for n, _ in kernel.parameters]
    return _function(name or kernel.name, kernel.source, parameters, kernel.nodes, kernel.tree, fixed)
