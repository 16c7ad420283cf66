"""The traced graph evaluated in single precision: what ArduPilot's 32-bit Lua computes, emulated.

ArduPilot builds Lua with ``LUA_32BITS``: every number of the onboard script is an IEEE single.
:func:`evaluate` runs a traced :class:`~agvfmu.fmi.native.trace.Program` or
:class:`~agvfmu.fmi.native.trace.Kernel` (the graph the Lua is printed from) with numpy scalars
of a chosen type, in the graph's order: ``numpy.float32`` gives the script's arithmetic in
single precision (``+ - * / sqrt`` correctly rounded as on the vehicle; ``sin cos exp`` from
numpy's single-precision loops, within an ulp or two of the autopilot's libm), ``float`` the
double precision of the Python law (bit for bit: the graph is the Python's own operations).

:func:`closed_loop` tracks a reference with the script's law, reference and limits (no vehicle
file: the kernels that hold the numbers; the predictor's are the same kind of arithmetic)
evaluated in either precision against the same simulated vehicle, so the two runs differ by the
precision alone: that is what single precision costs in tracking.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import Route
from ..core.response import Response, RoverModel
from ..fmi.native.trace import INPUTS, PARAMETERS, Branch, Kernel, Leaf, Node, Program
from ..mavlink.frames import Pose, ned_from_pose, omega_from_yaw_rate
from ..mavlink.plan import place_reference
from .script import OnboardPlan

__all__ = ["evaluate", "ClosedLoopRun", "closed_loop"]

Number = Callable[[Any], Any]


def _wrap(a: Any, number: Number) -> Any:
    """``wrap`` of the script (agvfmu.core.wrap_angle) in the given precision."""
    pi = number(math.pi)
    tau = number(2.0) * pi
    if a > -pi and a <= pi:
        return a
    m = number(math.fmod(float(pi - a), float(tau))) if number is float else np.fmod(pi - a, tau)
    if m * tau < number(0.0):  # Lua's % of floats (5.3): fmod, then the divisor's sign
        m = m + tau
    w = pi - m
    return w + tau if w <= -pi else w


def _copysign(a: Any, b: Any, number: Number) -> Any:
    m = abs(a)
    return -m if b < number(0.0) or (b == number(0.0) and math.copysign(1.0, float(b)) < 0.0) else m


def _value(
    nodes: tuple[Node, ...], index: int, inputs: Mapping[str, Any], memo: dict[int, Any], number: Number
) -> Any:
    if index in memo:
        return memo[index]
    node = nodes[index]
    op = node.op
    if op == "input":
        value = number(inputs[str(node.args[0])])
    elif op == "const":
        value = number(float.fromhex(str(node.args[0])))
    else:
        a = [_value(nodes, int(i), inputs, memo, number) for i in node.args]
        f: Any = np if number is not float else math
        operations: dict[str, Callable[[], Any]] = {
            "add": lambda: a[0] + a[1], "sub": lambda: a[0] - a[1], "mul": lambda: a[0] * a[1],
            "div": lambda: a[0] / a[1], "neg": lambda: -a[0], "gt": lambda: bool(a[0] > a[1]),
            "lt": lambda: bool(a[0] < a[1]), "ge": lambda: bool(a[0] >= a[1]),
            "le": lambda: bool(a[0] <= a[1]),
            "eq": lambda: bool(a[0] == a[1]), "ne": lambda: bool(a[0] != a[1]), "and": lambda: a[0] and a[1],
            "select": lambda: a[1] if a[0] else a[2], "sin": lambda: f.sin(a[0]), "cos": lambda: f.cos(a[0]),
            "sqrt": lambda: f.sqrt(a[0]), "exp": lambda: f.exp(a[0]), "fabs": lambda: abs(a[0]),
            "copysign": lambda: _copysign(a[0], a[1], number), "wrap": lambda: _wrap(a[0], number),
        }  # fmt: skip
        value = operations[op]()
    memo[index] = value
    return value


def evaluate(
    graph: Program | Kernel, inputs: Mapping[str, float], number: Number = np.float32
) -> tuple[Any, ...]:
    """The outputs of a traced program or kernel on ``inputs`` (by name), in ``number`` arithmetic."""
    memo: dict[int, Any] = {}
    if isinstance(graph, Kernel):  # a kernel's parameters may be nodes where a loop was cut
        memo = {i: number(inputs[name]) for name, i in graph.parameters}
    with np.errstate(all="ignore"):
        if isinstance(graph, Program):
            return tuple(_value(graph.nodes, i, inputs, memo, number) for _, i in graph.outputs)
        tree = graph.tree
        while isinstance(tree, Branch):
            true = _value(graph.nodes, tree.condition, inputs, memo, number)
            tree = tree.if_true if true else tree.if_false
        assert isinstance(tree, Leaf) and tree.outputs is not None
        return tuple(_value(graph.nodes, i, inputs, memo, number) for i in tree.outputs)


@dataclass(frozen=True)
class ClosedLoopRun:
    """One emulated run: per tick the time (s), the vehicle's pose and the command sent."""

    time: np.ndarray
    pose: np.ndarray
    commands: np.ndarray
    errors: np.ndarray
    """The position error at each pose's own instant (m), against the reference in double precision."""


def closed_loop(
    plan: OnboardPlan, response: Response, seconds: float, number: Number = np.float32,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0), speed_max: float = 2.0, yaw_rate_max: float = 2.0,
) -> ClosedLoopRun:  # fmt: skip
    """Track ``plan``'s reference with its law, reference and limits in ``number`` arithmetic.

    The onboard tick without a vehicle file (``plan.response`` must be None): the pose as the
    script reads it (NED from the vehicle, converted by its ``agv_pose``), the reference placed
    on the vehicle's start pose (``agv_place``) and sampled, the tracker, the limits, the
    setpoint; the vehicle a :class:`~agvfmu.core.response.RoverModel` of ``response`` in double
    precision, commanded every ``plan.period_ms``.
    """
    if plan.response is not None:
        raise ValueError("the emulated loop has no predictor or mapping: a plan without a vehicle file")
    kernels = plan.kernels()
    k = {kernel.name: kernel for kernel in kernels.kernels}
    gains = plan.gains
    vehicle = RoverModel(*start, response)
    ref, s0 = plan.reference, plan.start_pose
    ned = ned_from_pose(*vehicle.pose)
    pose0 = evaluate(k["agv_pose"], {"north": ned.north, "east": ned.east, "yaw": ned.yaw}, number)
    x0, y0, th0 = evaluate(k["agv_place"], {
        "x0": ref.x0, "y0": ref.y0, "theta0": ref.theta0, "start_x": s0.x, "start_y": s0.y,
        "start_theta": s0.theta, "x": pose0[0], "y": pose0[1], "theta": pose0[2],
    }, number)  # fmt: skip
    starts: list[tuple[Any, Any, Any]] = []
    if isinstance(ref, Route):
        x, y, th, s = x0, y0, th0, number(0.0)
        for segment in ref.segments:
            starts.append((x, y, th))
            join = {
                "x": x,
                "y": y,
                "theta": th,
                "s": s,
                "length": segment.length,
                "curvature": segment.curvature,
            }
            x, y, th, s = evaluate(k["agv_route_join"], join, number)
    exact = place_reference(ref, s0, Pose(*(float(v) for v in pose0)), 0.0)

    def sample(t: float) -> tuple[Any, ...]:
        if not isinstance(ref, Route):
            fields = {"t": t, "x0": x0, "y0": y0, "theta0": th0, "v": ref.v, "omega": ref.omega, "t0": 0.0}
            return evaluate(k["agv_constant_curvature"], fields, number)
        progress = {
            "t": t, "cruise_speed": ref.cruise_speed, "ramp_time": ref.ramp_time, "t0": 0.0,
            "duration": ref.duration, "length": ref.length,
        }  # fmt: skip
        s, v, dv = evaluate(k["agv_route_progress"], progress, number)
        s_starts = ref._s_starts
        i = len(s_starts) - 1
        while i > 0 and s_starts[i] > s:  # the script's search: Route.sample's bisect
            i -= 1
        seg_x, seg_y, seg_th = starts[i]
        segment = {
            "s": s, "v": v, "dv": dv, "seg_x": seg_x, "seg_y": seg_y, "seg_theta": seg_th,
            "seg_kappa": ref.segments[i].curvature, "seg_s": s_starts[i],
        }  # fmt: skip
        return evaluate(k["agv_route_sample"], segment, number)

    period = plan.period_ms
    times, poses, commands, errors = [], [], [], []
    ms = 0
    while ms * 1e-3 <= seconds:
        t = ms * 0.001
        vehicle.advance(t)
        ned = ned_from_pose(*vehicle.pose)
        pose = evaluate(k["agv_pose"], {"north": ned.north, "east": ned.east, "yaw": ned.yaw}, number)
        reference = sample(t)
        inputs = dict(zip(INPUTS, (*reference, *pose), strict=True))
        geometry = (plan.vehicle.wheel_radius, plan.vehicle.track_width, plan.vehicle.wheel_speed_max)
        inputs.update(zip(PARAMETERS, (gains.k1, gains.k2, gains.k3, gains.k4, *geometry), strict=True))
        left, right, *_ = evaluate(kernels.tracker, inputs, number)
        v, w, _ = evaluate(k["agv_limit"], {
            "omega_left": left, "omega_right": right, "speed_max": speed_max, "yaw_rate_max": yaw_rate_max,
        }, number)  # fmt: skip
        _, turn_deg = evaluate(k["agv_setpoint"], {"omega": w}, number)
        speed, omega = float(v), omega_from_yaw_rate(math.radians(float(turn_deg)))
        vehicle.command(t, speed, omega)
        true = exact.sample(t)
        times.append(t)
        poses.append(vehicle.pose)
        commands.append((speed, omega))
        errors.append(math.hypot(vehicle.pose[0] - true.x, vehicle.pose[1] - true.y))
        ms += period
    return ClosedLoopRun(np.array(times), np.array(poses), np.array(commands), np.array(errors))
