"""The onboard script's numbers, traced from the functions the gateway and the simulators run.

Each kernel here is one function of the project called on tracer values
(:mod:`agvfmu.fmi.native.trace`), on every path it can take; :mod:`.lua` prints it as one Lua
function. Nothing is restated: the kernels are

=====================  =======================================================================
``agv_pose``            :func:`agvfmu.mavlink.frames.pose_from_ned` (NED + yaw -> x east, y north,
                        theta CCW), its wrap the core's :func:`~agvfmu.core.wrap_angle`
``agv_place``           :func:`agvfmu.mavlink.plan.place_reference` (the rigid motion that puts the
                        scenario's start pose on the vehicle)
``agv_tracker``         :func:`~.trace.trace_tracker`: error, law, wheel speeds, wheel limit
``agv_error``           :func:`agvfmu.core.tracking_error` (the error at the measured pose's instant)
``agv_body``            :func:`agvfmu.core.body_velocity` (the law's applied wheel speeds)
``agv_limit``           :func:`agvfmu.mavlink.control.body_setpoint` (speed and yaw-rate limits)
``agv_scale``           :func:`agvfmu.mavlink.control.limit_command` (the mapped command within the
                        limits again, one factor on both; with a vehicle file)
``agv_command``         :func:`agvfmu.core.response.command_equations` (the car-like mapping; with a
                        vehicle file)
``agv_speed_bias``      :func:`agvfmu.core.response.speed_bias_step` and :func:`~agvfmu.core.response.
                        speed_bias_estimate` (:class:`~agvfmu.core.response.SpeedBias`; with a
                        vehicle file)
``agv_less_bias``       :func:`agvfmu.core.response.speed_less_bias` (with a vehicle file)
``agv_forward``         :func:`agvfmu.mavlink.frames.speed_from_ned_velocity` (with a vehicle file)
``agv_setpoint``        :func:`agvfmu.mavlink.frames.yaw_rate_from_omega` and ``math.degrees``
``agv_radians``         ``math.radians`` (ATC_STR_RAT_MAX is in deg/s)
``agv_speed_channel``,  ``agvfmu.core.response._channel`` (:func:`~agvfmu.core.response.setpoint_response`)
``agv_yaw_channel``     of each of the predictor's channels, with its lag and limit
``agv_deliver``         :func:`agvfmu.core.response.delivered_yaw_rate`
``agv_move``            :meth:`agvfmu.core.response.RoverModel._move` (one exact arc)
``agv_pose_at``         :meth:`~agvfmu.core.response.RoverModel.pose_at` on the segment found
``agv_predict``         :func:`~agvfmu.core.response.compose_pose` of :func:`~agvfmu.core.response.
                        relative_pose` (:meth:`~agvfmu.core.response.DelayPredictor.predict`)
=====================  =======================================================================

and the reference's kernels the native C uses (:func:`agvfmu.fmi.native.codegen.reference_kernels`:
the constant-curvature sample, the route's progress, sample and join). The vehicle's response
is fixed when the script is generated, so its fields are constants of the kernels (a branch on
one is decided by the tracer); gains, limits and poses are inputs.

What is written by hand in the Lua is what holds state or walks a list: the dead-time queue
and the sub-steps of :meth:`~agvfmu.core.response.RoverModel.advance` (the schedule of
:func:`~agvfmu.core.plant.follow_dead_time`), the history ring :meth:`~agvfmu.core.response.
RoverModel.pose_at` searches, the delay line of :class:`~agvfmu.core.response.ChannelAlignment`,
the route's segment search (``bisect``) and the safety rules (:class:`agvfmu.mavlink.safety.
FaultWatch`). The tests run the script against the Python objects themselves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..core import Response, tracking_error
from ..core.kinematics import body_velocity, select_scalar
from ..core.response import (
    SPEED_BIAS_LIMIT,
    SPEED_BIAS_TIME,
    SPEED_BIAS_WINDOW,
    RoverModel,
    _channel,
    command_equations,
    compose_pose,
    delivered_yaw_rate,
    relative_pose,
    speed_bias_estimate,
    speed_bias_step,
    speed_less_bias,
)
from ..fmi.native.codegen import reference_kernels
from ..fmi.native.trace import (
    MATH,
    WRAP,
    Kernel,
    Namespace,
    Program,
    Traced,
    retarget,
    select,
    trace_kernel,
    trace_tracker,
)
from ..mavlink.control import body_setpoint, limit_command
from ..mavlink.frames import pose_from_ned, speed_from_ned_velocity, yaw_rate_from_omega
from ..mavlink.plan import place_reference

__all__ = ["OnboardKernels", "onboard_kernels", "DELIVERY_FLOOR"]

DELIVERY_FLOOR = 0.1
""":func:`~agvfmu.core.response.command_for`'s ``delivery_floor``, which the gateway leaves at its default."""


def _choose(condition: Any, if_true: Any, if_false: Any) -> Any:
    """The scalar select the core is handed: a node on a traced comparison, else Python's own."""
    if isinstance(condition, Traced):
        return select(condition, if_true, if_false)
    return select_scalar(condition, if_true, if_false)


def _flag(value: Any) -> Any:
    """A comparison as a number (1.0 or 0.0): kernels return numbers only."""
    return select(value, 1.0, 0.0) if isinstance(value, Traced) else (1.0 if value else 0.0)


_TRUSTED_MATH = Namespace(**vars(MATH), isfinite=lambda value: True)
"""``math`` for :func:`body_setpoint`: the script checks the law's output for non-finite numbers
(a named fault) before the limits, so inside them every number is finite."""


def _pose_kernel() -> Kernel:
    convert = retarget(pose_from_ned, wrap_angle=WRAP)
    return trace_kernel(
        "agv_pose", "agvfmu.mavlink.frames.pose_from_ned", ("north", "east", "yaw"), ("x", "y", "theta"),
        lambda v: tuple(convert(v["north"], v["east"], v["yaw"])),
    )  # fmt: skip


def _place_kernel() -> Kernel:
    place = retarget(place_reference, dataclasses=Namespace(replace=lambda reference, **fields: fields))

    def run(v: dict[str, Traced]) -> Any:
        reference = Namespace(x0=v["x0"], y0=v["y0"], theta0=v["theta0"])
        start = Namespace(x=v["start_x"], y=v["start_y"], theta=v["start_theta"])
        vehicle = Namespace(x=v["x"], y=v["y"], theta=v["theta"])
        placed = place(reference, start, vehicle, 0.0)
        return placed["x0"], placed["y0"], placed["theta0"]

    inputs = ("x0", "y0", "theta0", "start_x", "start_y", "start_theta", "x", "y", "theta")
    return trace_kernel(
        "agv_place", "agvfmu.mavlink.plan.place_reference", inputs, ("x0_out", "y0_out", "theta0_out"), run
    )


def _error_kernel() -> Kernel:
    error = retarget(tracking_error, wrap_angle=WRAP)
    names = ("x", "y", "theta", "x_ref", "y_ref", "theta_ref")
    return trace_kernel(
        "agv_error", "agvfmu.core.tracking_error", names, ("x_e", "y_e", "theta_e"),
        lambda v: tuple(error(*(v[n] for n in names))),
    )  # fmt: skip


def _body_kernel(wheel_radius: float, track_width: float) -> Kernel:
    vehicle = Namespace(wheel_radius=wheel_radius, track_width=track_width)
    return trace_kernel(
        "agv_body", "agvfmu.core.body_velocity", ("omega_left", "omega_right"), ("v", "omega"),
        lambda v: body_velocity(v["omega_left"], v["omega_right"], vehicle),  # type: ignore[arg-type]
    )  # fmt: skip


def _limit_kernel(wheel_radius: float, track_width: float) -> Kernel:
    limit = retarget(body_setpoint, math=_TRUSTED_MATH)
    vehicle = Namespace(wheel_radius=wheel_radius, track_width=track_width)

    def run(v: dict[str, Traced]) -> Any:
        output = Namespace(omega_left=v["omega_left"], omega_right=v["omega_right"])
        limits = Namespace(speed_max=v["speed_max"], yaw_rate_max=v["yaw_rate_max"])
        speed, omega, limited = limit(output, vehicle, limits)
        return speed, omega, _flag(limited)

    inputs = ("omega_left", "omega_right", "speed_max", "yaw_rate_max")
    return trace_kernel(
        "agv_limit", "agvfmu.mavlink.control.body_setpoint", inputs, ("v", "omega", "limited"), run
    )


def _scale_kernel() -> Kernel:
    def run(v: dict[str, Traced]) -> Any:
        limits = Namespace(speed_max=v["speed_max"], yaw_rate_max=v["yaw_rate_max"])
        speed, omega, _ = limit_command(v["v"], v["omega"], limits)  # type: ignore[arg-type]  # traced
        return speed, omega

    inputs = ("v", "omega", "speed_max", "yaw_rate_max")
    return trace_kernel(
        "agv_scale", "agvfmu.mavlink.control.limit_command", inputs, ("v_out", "omega_out"), run
    )


def _command_kernel(response: Response) -> Kernel:
    def run(v: dict[str, Traced]) -> Any:
        return command_equations(
            response, v["v"], v["omega"], v["speed_now"], v["v_ref"], v["yaw_rate_max"], DELIVERY_FLOOR,
            abs, min, max, MATH.copysign, _choose, bool, v["dv_ref"], v["domega_ref"],
        )  # fmt: skip

    inputs = ("v", "omega", "speed_now", "v_ref", "yaw_rate_max", "dv_ref", "domega_ref")
    return trace_kernel(
        "agv_command", "agvfmu.core.response.command_equations (command_for's, with this vehicle's response)",
        inputs, ("v_ask", "omega_ask"), run, equality=True,
    )  # fmt: skip


def _speed_bias_kernel() -> Kernel:
    def run(v: dict[str, Traced]) -> Any:
        along, reported, elapsed = speed_bias_step(
            v["along"], v["reported"], v["elapsed"], v["v_prev"], v["dx"], v["dy"], v["theta_prev"],
            v["theta"], v["v"], v["dt"], SPEED_BIAS_TIME, MATH.exp, MATH.cos, MATH.sin, WRAP,
        )  # fmt: skip
        return along, reported, elapsed, speed_bias_estimate(along, reported, elapsed, SPEED_BIAS_WINDOW,
                                                             SPEED_BIAS_LIMIT)  # fmt: skip

    return trace_kernel(
        "agv_speed_bias", "agvfmu.core.response.speed_bias_step, speed_bias_estimate",
        ("along", "reported", "elapsed", "v_prev", "dx", "dy", "theta_prev", "theta", "v", "dt"),
        ("along", "reported", "elapsed", "bias"), run,
    )  # fmt: skip


def _less_bias_kernel() -> Kernel:
    return trace_kernel(
        "agv_less_bias",
        "agvfmu.core.response.speed_less_bias",
        ("v", "bias", "speed_max"),
        ("v",),
        lambda v: (speed_less_bias(v["v"], v["bias"], v["speed_max"]),),
    )


def _forward_kernel() -> Kernel:
    def run(v: dict[str, Traced]) -> Any:
        forward = retarget(speed_from_ned_velocity)
        return (forward(v["vn"], v["ve"], v["theta"]),)

    return trace_kernel(
        "agv_forward", "agvfmu.mavlink.frames.speed_from_ned_velocity", ("vn", "ve", "theta"), ("v",), run
    )


def _setpoint_kernel() -> Kernel:
    def run(v: dict[str, Traced]) -> Any:
        yaw_rate = yaw_rate_from_omega(v["omega"])  # type: ignore[arg-type]  # traced, not a float
        return yaw_rate, MATH.degrees(yaw_rate)

    return trace_kernel(
        "agv_setpoint", "agvfmu.mavlink.frames.yaw_rate_from_omega, math.degrees", ("omega",),
        ("yaw_rate", "turn_rate_deg"), run,
    )  # fmt: skip


def _radians_kernel() -> Kernel:
    return trace_kernel(
        "agv_radians", "math.radians", ("deg",), ("rad",), lambda v: (MATH.radians(v["deg"]),)
    )


def _predictor_kernels(model: Response) -> tuple[Kernel, ...]:
    """The predictor's model (the lead model of the aligned response) as kernels."""
    channel = retarget(_channel, select_scalar=_choose)

    def channel_kernel(name: str, lag: float, accel: float) -> Kernel:
        return trace_kernel(
            name, f"agvfmu.core.response._channel (setpoint_response), lag {lag:g} s, limit {accel:g}",
            ("l", "w", "target", "dt"), ("l_out", "w_out", "mean_out"),
            lambda v: channel(v["l"], v["w"], v["target"], v["dt"], lag, accel),
        )  # fmt: skip

    def deliver(v: dict[str, Traced]) -> Any:
        return (delivered_yaw_rate(v["channel"], v["speed"], model, abs, min, MATH.copysign, _choose),)

    move = retarget(RoverModel._move)

    def run_move(v: dict[str, Traced]) -> Any:
        state = Namespace(x=v["x"], y=v["y"], theta=v["theta"], _keep=0.0)  # the history is the Lua's ring
        move(state, 0.0, v["v"], v["omega"], v["dt"])
        return state.x, state.y, state.theta

    pose_at = retarget(RoverModel.pose_at, bisect=Namespace(bisect_right=lambda history, t, key: 1))

    def run_pose_at(v: dict[str, Traced]) -> Any:
        names = ("t", "x", "y", "theta", "v", "omega")
        segment = Namespace(**{n: v["seg_" + n] for n in names})
        now = (v["model_x"], v["model_y"], v["model_theta"])
        state = Namespace(_history=[segment], t=v["model_t"], pose=now)
        return tuple(pose_at(state, v["t"]))

    def run_predict(v: dict[str, Traced]) -> Any:
        start = (v["start_x"], v["start_y"], v["start_theta"])
        end = (v["end_x"], v["end_y"], v["end_theta"])
        motion = relative_pose(start, end, MATH.cos, MATH.sin)
        return compose_pose((v["x"], v["y"], v["theta"]), motion, MATH.cos, MATH.sin)

    pose = ("x", "y", "theta")
    return (
        channel_kernel("agv_speed_channel", model.speed_lag, model.accel_max),
        channel_kernel("agv_yaw_channel", model.yaw_lag, model.yaw_accel_max),
        trace_kernel(
            "agv_deliver", "agvfmu.core.response.delivered_yaw_rate (this vehicle's delivery)",
            ("channel", "speed"), ("omega",), deliver,
        ),
        trace_kernel(
            "agv_move", "agvfmu.core.response.RoverModel._move", ("x", "y", "theta", "v", "omega", "dt"),
            ("x_out", "y_out", "theta_out"), run_move,
        ),
        trace_kernel(
            "agv_pose_at", "agvfmu.core.response.RoverModel.pose_at, on the segment the Lua found",
            ("t", "model_t", "model_x", "model_y", "model_theta")
            + tuple("seg_" + n for n in ("t", "x", "y", "theta", "v", "omega")),
            ("x_out", "y_out", "theta_out"), run_pose_at,
        ),
        trace_kernel(
            "agv_predict", "agvfmu.core.response.compose_pose(pose, relative_pose(start, end))",
            pose + tuple("start_" + n for n in pose) + tuple("end_" + n for n in pose),
            ("x_out", "y_out", "theta_out"), run_predict,
        ),
    )  # fmt: skip


@dataclass(frozen=True)
class OnboardKernels:
    """Every traced function one onboard script uses.

    Attributes
    ----------
    tracker : Program
        The tracker (inputs and parameters of AGVTracker, its outputs).
    kernels : tuple of Kernel
        The rest, each printed as a Lua function of its name.
    """

    tracker: Program
    kernels: tuple[Kernel, ...]

    def kernel(self, name: str) -> Kernel:
        return next(k for k in self.kernels if k.name == name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.kernels)


_REFERENCE = {
    "route": ("agv_route_progress", "agv_route_sample", "agv_route_join"),
    "constant": ("agv_constant_curvature",),
}


def onboard_kernels(
    route: bool, wheel_radius: float, track_width: float, response: Response | None, model: Response | None
) -> OnboardKernels:
    """The kernels of one script.

    Parameters
    ----------
    route : bool
        The reference is a :class:`~agvfmu.core.Route` (else :class:`~agvfmu.core.ConstantCurvature`).
    wheel_radius, track_width : float
        The tracker's geometry, m.
    response : Response or None
        The vehicle's response the commands are mapped through (None: no vehicle file).
    model : Response or None
        The predictor's model (the lead model of the aligned response; None: no prediction).
    """
    wanted = _REFERENCE["route" if route else "constant"]
    kernels: list[Kernel] = [k for k in reference_kernels() if k.name in wanted]
    makers: list[Callable[[], Kernel]] = [
        _pose_kernel, _place_kernel, _error_kernel, _setpoint_kernel, _radians_kernel,
        lambda: _body_kernel(wheel_radius, track_width), lambda: _limit_kernel(wheel_radius, track_width),
    ]  # fmt: skip
    kernels += [make() for make in makers]
    if response is not None:
        kernels += [
            _command_kernel(response),
            _scale_kernel(),
            _speed_bias_kernel(),
            _less_bias_kernel(),
            _forward_kernel(),
        ]
    if model is not None:
        kernels += _predictor_kernels(model)
    return OnboardKernels(trace_tracker(), tuple(kernels))
