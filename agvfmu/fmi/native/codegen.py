"""Generate the native tracker's C from the one definition of the law.

The core writes each piece of the tracker once, over the operations it is handed:
:func:`agvfmu.core.law.error_equations`, :func:`agvfmu.core.law.law_equations`,
:func:`agvfmu.core.kinematics.wheel_speeds` and
:func:`agvfmu.core.kinematics.saturation_equations`. Here they are evaluated on sympy symbols,
stage by stage (error, law, wheels, limit), each stage reduced by common-subexpression
elimination and printed as C99. The only primitives the C gets by hand are the elementary
functions (``sin``, ``cos``, ``sqrt``, ``fabs``, ``fmax`` from libm) and
``agv_wrap_angle``, the C twin of :func:`agvfmu.core.wrap_angle` (floor modulo, as Python's
``%``), in ``agv_tracker_native.c``.

``python -m agvfmu.fmi.native.codegen`` rewrites ``generated/agv_tracker_law.h``; a test fails
when the file in the repository differs from what this module generates.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

from ..interface import TRACKER

__all__ = ["INPUTS", "PARAMETERS", "OUTPUTS", "generate_law_header", "LAW_HEADER"]

INPUTS = TRACKER.inputs
PARAMETERS = TRACKER.parameters
OUTPUTS = TRACKER.outputs

LAW_HEADER = Path(__file__).resolve().parent / "generated" / "agv_tracker_law.h"


def _printer() -> Any:
    from sympy import Pow, Rational
    from sympy.printing.c import C99CodePrinter

    class Printer(C99CodePrinter):  # type: ignore[misc]
        """C99 with small powers as products (no pow() calls on the hot path)."""

        def _print_Pow(self, expr: Pow) -> str:
            base, exponent = expr.args
            b = self.parenthesize(base, 100)
            if exponent == 2:
                return f"({b}*{b})"
            if exponent == -1:
                return f"(1.0/{b})"
            if exponent == Rational(1, 2):
                return f"sqrt({self._print(base)})"
            if exponent == Rational(-1, 2):
                return f"(1.0/sqrt({self._print(base)}))"
            if exponent == Rational(3, 2):
                return f"({b}*sqrt({self._print(base)}))"
            if exponent == Rational(-3, 2):
                return f"(1.0/({b}*sqrt({self._print(base)})))"
            return str(super()._print_Pow(expr))

    return Printer()


def _stage(printer: Any, results: list[tuple[str, Any]], prefix: str) -> list[str]:
    """C statements assigning ``results`` (name, expression), with shared subexpressions."""
    import sympy as sp

    names = [name for name, _ in results]
    replacements, reduced = sp.cse(
        [expr for _, expr in results], symbols=sp.numbered_symbols(prefix), optimizations="basic"
    )
    lines = [f"    const double {symbol} = {printer.doprint(expr)};" for symbol, expr in replacements]
    for name, expr in zip(names, reduced, strict=True):
        lines.append(f"    {name} = {printer.doprint(expr)};")
    return lines


def generate_law_header() -> str:
    """The text of ``agv_tracker_law.h``: one static function evaluating the tracker."""
    import sympy as sp

    from ...core.kinematics import saturation_equations, wheel_speeds
    from ...core.law import error_equations, law_equations

    printer = _printer()
    x_r, y_r, th_r, v_r, w_r, dv_r, dw_r, x, y, th = sp.symbols(INPUTS, real=True)
    k1, k2, k3, k4, r, b, limit = sp.symbols(PARAMETERS, real=True)
    heading, theta_e, x_e, y_e = sp.symbols("heading theta_e x_e y_e", real=True)
    v, omega, left, right = sp.symbols("v omega left right", real=True)

    error = error_equations(x_r - x, y_r - y, heading, sp.sin, sp.cos)
    law = law_equations(x_e, y_e, theta_e, v_r, w_r, dv_r, dw_r, k1, k2, k3, k4, sp.sin, sp.cos, sp.sqrt)
    wheels = wheel_speeds(v, omega, SimpleNamespace(wheel_radius=r, track_width=b))  # type: ignore[arg-type]

    def select(condition: Any, a: Any, otherwise: Any) -> Any:
        return sp.Piecewise((a, condition), (otherwise, True))

    limited = saturation_equations(left, right, limit, sp.Abs, sp.Max, select)

    body = ["    const double heading = agv_wrap_angle(theta);"]
    body.append("    double x_e, y_e, v, omega, left, right, omega_left, omega_right;")
    body.append("    const double theta_e = agv_wrap_angle(theta_ref - theta);")
    body += _stage(printer, [("x_e", error[0]), ("y_e", error[1])], "e")
    body += _stage(printer, [("v", law[0]), ("omega", law[1])], "l")
    body += _stage(printer, [("left", wheels[0]), ("right", wheels[1])], "w")
    body += _stage(printer, [("omega_left", limited[0]), ("omega_right", limited[1])], "s")
    body.append(f"    out->saturated = {printer.doprint(limited[2].subs({}))};")
    for name, value in (
        ("omega_left", "omega_left"), ("omega_right", "omega_right"), ("v_cmd", "v"),
        ("omega_cmd", "omega"), ("x_e", "x_e"), ("y_e", "y_e"), ("theta_e", "theta_e"),
    ):  # fmt: skip
        body.append(f"    out->{name} = {value};")
    inputs = "".join(f"    const double {n} = in[{i}];\n" for i, n in enumerate(INPUTS))
    parameters = "".join(f"    const double {n} = p[{i}];\n" for i, n in enumerate(PARAMETERS))
    fields = "".join(f"    double {n};\n" for n in OUTPUTS[:-1]) + "    int saturated;\n"
    return f"""/* GENERATED by agvfmu.fmi.native.codegen from agvfmu.core (error_equations, law_equations,
 * wheel_speeds, saturation_equations) with sympy {sp.__version__}. Do not edit: regenerate with
 *     python -m agvfmu.fmi.native.codegen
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


# -- the variable table and the rest of the FMI 3.0 interface -----------------------------

MODEL_HEADER = LAW_HEADER.parent / "agv_tracker_model.h"
FMI3_STUBS = LAW_HEADER.parent / "agv_fmi3_unsupported.h"
_IMPLEMENTED_FMI3 = {
    "GetVersion", "InstantiateCoSimulation", "FreeInstance", "SetDebugLogging",
    "EnterInitializationMode", "ExitInitializationMode", "Terminate", "Reset", "GetFloat64",
    "SetFloat64", "GetBoolean", "GetFMUState", "SetFMUState", "FreeFMUState",
    "SerializedFMUStateSize", "SerializeFMUState", "DeserializeFMUState", "EnterStepMode", "DoStep",
}  # fmt: skip


def tracker_variables() -> tuple[Any, ...]:
    """AGVTracker's interface: the native tracker has exactly these variables, in this order."""
    variables = TRACKER.variables
    names = tuple(v.name for v in variables)
    if names != INPUTS + PARAMETERS + OUTPUTS:
        raise RuntimeError(f"the tracker's variables are not inputs, parameters, outputs: {names}")
    return variables


def guid(law_header: str) -> str:
    """A GUID that changes exactly when the generated equations or the variables change."""
    import uuid

    signature = law_header + "|".join(f"{v.name}:{v.type}:{v.start}" for v in tracker_variables())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "agvfmu:AGVTrackerNative:" + signature)) + "}"


def generate_model_header(law_header: str) -> str:
    variables = tracker_variables()
    n_in, n_par, n_out = len(INPUTS), len(PARAMETERS), len(OUTPUTS) - 1
    names = ", ".join(f'"{v.name}"' for v in variables)
    starts = ", ".join(repr(float(v.start)) for v in variables[: n_in + n_par])
    positive = ", ".join("1" if (v.min or 0.0) > 0.0 else "0" for v in variables[n_in : n_in + n_par])
    return f"""/* GENERATED by agvfmu.fmi.native.codegen from fmu_src/agv_tracker.py's declarations.
 * Do not edit: regenerate with  python -m agvfmu.fmi.native.codegen
 * Value references: inputs 0..{n_in - 1}, parameters {n_in}..{n_in + n_par - 1},
 * Real outputs {n_in + n_par}..{n_in + n_par + n_out - 1}, saturated {n_in + n_par + n_out},
 * FMI 3.0 time {n_in + n_par + n_out + 1}.
 */
#ifndef AGV_TRACKER_MODEL_H
#define AGV_TRACKER_MODEL_H

#define AGV_GUID "{guid(law_header)}"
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


def generate_fmi3_stubs() -> str:
    """Every other function of the FMI 3.0 interface, each refusing with fmi3Error."""
    import re

    import fmpy

    header = (Path(fmpy.__file__).parent / "c-code" / "fmi3FunctionTypes.h").read_text()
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


def generated_sources() -> dict[Path, str]:
    law = generate_law_header()
    return {LAW_HEADER: law, MODEL_HEADER: generate_model_header(law), FMI3_STUBS: generate_fmi3_stubs()}


def write_generated() -> list[Path]:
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
