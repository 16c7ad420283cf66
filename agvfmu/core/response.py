"""A vehicle's response to body setpoints, channel by channel, and the dead-time predictor over it.

:class:`~.plant.DiffDrivePlant` (the AGVPlant FMU) models the vehicle at its wheels: one dead
time and one lag for both. A rover driven through its autopilot answers a (speed, yaw rate)
setpoint instead, and its two channels differ (DESIGN section 8, ArduPilot Rover's simulator:
about 0.25 s dead time on speed and a 1 m/s^2 limit, the yaw rate at 90 % in 0.17 s; the car-
like frame delivers only part of the yaw rate at low speed and cannot turn in place).
:class:`Response` holds such a response, :class:`RoverModel` simulates it, and
:class:`DelayPredictor` uses it to predict the pose at the instant a setpoint sent now acts.

Each channel is :func:`setpoint_response` (its setpoint's rate limited, then a first-order lag
behind it, as in ArduPilot Rover's controllers) behind its own dead time, scheduled by
:func:`~.plant.follow_dead_time`; the pose
moves along the exact arc of :func:`~.kinematics.arc_displacement` over each internal
sub-step. :func:`delivered_yaw_rate` is what the car-like frame lets through. The functions
are written over the operations they are handed, so the batch simulator runs the same
equations on arrays of runs.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple, Protocol

from .angles import wrap_angle
from .kinematics import arc_displacement, select_scalar
from .params import check_finite
from .plant import PlantOptions, follow_dead_time, wheel_response

__all__ = [
    "Response",
    "ResponseLike",
    "RoverModel",
    "RoverPose",
    "DelayPredictor",
    "ChannelAlignment",
    "delivered_yaw_rate",
    "setpoint_response",
    "speed_trim",
    "SpeedBias",
    "speed_bias_step",
    "speed_bias_estimate",
    "speed_less_bias",
    "SPEED_BIAS_TIME",
    "SPEED_BIAS_WINDOW",
    "SPEED_BIAS_LIMIT",
    "limit_command",
    "limit_factor",
    "clip_setpoint",
    "command_for",
    "command_equations",
    "compose_pose",
    "relative_pose",
]

_GAINS = ("speed_gain", "yaw_gain")
_SIGNED = ("heading_offset",)


@dataclass(frozen=True, slots=True)
class Response:
    """How a vehicle answers a (speed, yaw rate) setpoint; the defaults give the ideal vehicle.

    Attributes
    ----------
    speed_dead_time, yaw_dead_time : float
        Delay from a setpoint to the start of its action on speed / on yaw rate, s.
    speed_lag, yaw_lag : float
        First-order time constants of the two channels, s (0 = none).
    accel_max : float
        Limit on the rate of the speed setpoint, m/s^2 (0 = none): the speed channel lags
        behind the limited setpoint (:func:`setpoint_response`, ArduPilot's ATC_ACCEL_MAX).
    yaw_accel_max : float
        Limit on the rate of the yaw-rate setpoint, rad/s^2 (0 = none; ATC_STR_ACC_MAX).
    speed_gain, yaw_gain : float
        Steady-state delivery: speed (yaw rate) reached per unit asked, > 0.
    speed_trim_time : float
        Integral action of the vehicle's own speed controller, s (0 = none): the speed channel
        follows ``speed_gain`` times the speed asked plus a trim, and the trim integrates what
        the channel lacks of ``speed_gain`` times the asked speed over this time. The channel
        still settles at ``speed_gain`` times the asked speed, but a ramp's lag winds the trim
        up and the speed overshoots after it (ArduPilot Rover's ATC_SPEED_I: 5-30 % on SITL).
    yaw_full_speed : float
        Car-like delivery: below this speed (m/s) the yaw rate delivered falls in proportion
        to the speed, so at rest the vehicle cannot turn (0 = turns in place).
    turn_radius_min : float
        Tightest turn the vehicle can drive, m: |yaw rate| <= |speed| / turn_radius_min
        (0 = none).
    speed_max, yaw_rate_max : float
        The vehicle's own caps on the speed and the yaw rate asked, m/s and rad/s (0 = none):
        a setpoint beyond is clipped to them (ArduPilot Rover: WP_SPEED, ATC_STR_RAT_MAX). A
        gateway bounds its commands by them too (:func:`limit_command`).
    heading_offset : float
        Error of the heading the vehicle reports, rad (an estimator's yaw error: ArduPilot's
        EKF on SITL, about 1.5-2 degrees while driving); the model itself ignores it, a plant
        reports its pose with it. May be negative.
    pose_delay : float
        Age of a pose when it arrives (its transport delay), s.
    pose_rate : float
        Rate the poses arrive at, Hz (0 = unknown); informative, the model does not sample.
    internal_step : float
        Largest internal integration step while a channel is moving, s.
    """

    speed_dead_time: float = 0.0
    speed_lag: float = 0.0
    accel_max: float = 0.0
    speed_gain: float = 1.0
    speed_trim_time: float = 0.0
    yaw_dead_time: float = 0.0
    yaw_lag: float = 0.0
    yaw_accel_max: float = 0.0
    yaw_gain: float = 1.0
    yaw_full_speed: float = 0.0
    turn_radius_min: float = 0.0
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0
    heading_offset: float = 0.0
    pose_delay: float = 0.0
    pose_rate: float = 0.0
    internal_step: float = 1e-3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = check_finite("Response", f.name, getattr(self, f.name))
            object.__setattr__(self, f.name, value)
            if value < 0.0 and f.name not in _SIGNED:
                raise ValueError(f"Response.{f.name} must be >= 0, got {value!r}")
        for name in (*_GAINS, "internal_step"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"Response.{name} must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_plant(cls, options: PlantOptions, wheel_radius: float) -> Response:
        """The channel response of a :class:`~.plant.DiffDrivePlant`'s options, as near as it goes.

        Dead time and lag carry over to both channels exactly (the wheel equations are
        linear in the body velocity); the wheels' own acceleration limit becomes a forward
        one of ``wheel_accel_max * wheel_radius`` (exact on a straight line only, and only
        without a lag: the wheels limit their own rate, a response its setpoint's).
        """
        return cls(
            speed_dead_time=options.dead_time,
            yaw_dead_time=options.dead_time,
            speed_lag=options.wheel_lag,
            yaw_lag=options.wheel_lag,
            accel_max=options.wheel_accel_max * wheel_radius,
        )

    def on_grid(self, step: float) -> Response:
        """The nearest response whose pose delay and dead times are whole numbers of ``step`` s.

        For simulators that keep poses, predictions and held commands on a time grid (the
        batch): the prediction horizon (pose delay + dead time) and the channel-alignment hold
        (the difference of the dead times) are then whole steps too. Each moves by at most
        ``step / 2``.
        """
        check_finite("Response.on_grid", "step", step)
        if step <= 0.0:
            raise ValueError(f"Response.on_grid: step must be > 0, got {step!r}")
        return replace(
            self,
            pose_delay=round(self.pose_delay / step) * step,
            speed_dead_time=round(self.speed_dead_time / step) * step,
            yaw_dead_time=round(self.yaw_dead_time / step) * step,
        )

    @property
    def car_like(self) -> bool:
        """True when the vehicle cannot turn in place."""
        return self.yaw_full_speed > 0.0 or self.turn_radius_min > 0.0

    @property
    def has_dynamics(self) -> bool:
        return any(getattr(self, n) > 0.0 for n in ("speed_lag", "accel_max", "yaw_lag", "yaw_accel_max"))

    @property
    def prediction_horizon(self) -> float:
        """How far past a measured pose a setpoint sent now first acts: pose delay + shorter dead time, s."""
        return self.pose_delay + min(self.speed_dead_time, self.yaw_dead_time)

    def lead_model(self) -> tuple[float, Response]:
        """The predictor's lead (the shorter dead time, s) and the response with it out of both channels."""
        lead = min(self.speed_dead_time, self.yaw_dead_time)
        return lead, replace(
            self, speed_dead_time=self.speed_dead_time - lead, yaw_dead_time=self.yaw_dead_time - lead
        )

    def plant_options(self, wheel_radius: float) -> PlantOptions:
        """The nearest :class:`~.plant.DiffDrivePlant` options (for the AGVPlant FMU).

        One dead time and one lag for both wheels: the speed channel's (the one that sets the
        loop's delay); the forward acceleration limit as a wheel's. What the wheel model cannot
        hold (a second dead time, gains, car-like steering) is dropped: use the response model
        itself where it matters.
        """
        return PlantOptions(
            dead_time=self.speed_dead_time,
            wheel_lag=self.speed_lag,
            wheel_accel_max=self.accel_max / wheel_radius,
        )


class ResponseLike(Protocol):
    """The fields of a :class:`Response` that the equation functions read (:func:`delivered_yaw_rate`,
    :func:`clip_setpoint`, :func:`speed_trim`, :func:`command_equations`): floats, or arrays of runs
    (the batch's responses)."""

    @property
    def speed_lag(self) -> Any: ...
    @property
    def speed_gain(self) -> Any: ...
    @property
    def speed_trim_time(self) -> Any: ...
    @property
    def yaw_lag(self) -> Any: ...
    @property
    def yaw_gain(self) -> Any: ...
    @property
    def yaw_full_speed(self) -> Any: ...
    @property
    def turn_radius_min(self) -> Any: ...
    @property
    def speed_max(self) -> Any: ...
    @property
    def yaw_rate_max(self) -> Any: ...


def delivered_yaw_rate(
    channel: Any,
    speed: Any,
    response: ResponseLike,
    absolute: Callable[[Any], Any],
    minimum: Callable[[Any, Any], Any],
    copysign: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
    any_true: Callable[[Any], bool] = bool,
) -> Any:
    """The yaw rate (rad/s) a vehicle turns at, from its yaw channel's value and its speed (m/s).

    ``yaw_gain`` times the channel, scaled down in proportion to the speed below
    ``yaw_full_speed``, and bounded by ``|speed| / turn_radius_min``. Written over the
    operations it is handed (floats: ``abs``, ``min``, ``math.copysign``, a scalar select;
    arrays: ``np.abs``, ``np.minimum``, ``np.copysign``, ``np.where``, ``np.any``, with the
    fields of ``response`` arrays of runs, 0 meaning "none" run by run).
    """
    omega = response.yaw_gain * channel
    full = response.yaw_full_speed
    if any_true(full > 0.0):
        scale = minimum(absolute(speed) / select(full > 0.0, full, 1.0), 1.0)
        omega = omega * select(full > 0.0, scale, 1.0)
    radius = response.turn_radius_min
    if any_true(radius > 0.0):
        bound = absolute(speed) / select(radius > 0.0, radius, 1.0)
        omega = select((radius > 0.0) & (absolute(omega) > bound), copysign(bound, omega), omega)
    return omega


def limit_factor(
    v: Any,
    omega: Any,
    speed_max: Any,
    yaw_rate_max: Any,
    absolute: Callable[[Any], Any],
    minimum: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
) -> Any:
    """The one factor in (0, 1] that brings a command (v m/s, omega rad/s) within a vehicle's caps.

    It brings the larger excess to its cap (``speed_max``, ``yaw_rate_max``; 0 = none); applied to
    both, it keeps the command's curvature. Written over the operations it is handed (floats:
    ``abs``, ``min``, a scalar select; arrays: ``np.abs``, ``np.minimum``, ``np.where``).
    """
    one = 1.0 + 0.0 * v
    speed_scale = _cap_factor(absolute(v), speed_max, one, select)
    return minimum(speed_scale, _cap_factor(absolute(omega), yaw_rate_max, one, select))


def _cap_factor(magnitude: Any, cap: Any, one: Any, select: Callable[[Any, Any, Any], Any]) -> Any:
    """cap / magnitude where a cap (> 0) is exceeded, else ``one`` (the guard keeps arrays from 0 / 0)."""
    return select((cap > 0.0) & (magnitude > cap), cap / select(magnitude > 0.0, magnitude, 1.0), one)


def limit_command(
    v: Any,
    omega: Any,
    speed_max: Any,
    yaw_rate_max: Any,
    absolute: Callable[[Any], Any],
    minimum: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
) -> tuple[Any, Any, Any]:
    """A command (v m/s, omega rad/s) within a vehicle's caps, its curvature kept: (v, omega, limited).

    Both are scaled by :func:`limit_factor`, as a gateway bounds the law's command before it is
    sent; ``limited`` is true where that factor is below 1 (the command is held at a limit).
    """
    scale = limit_factor(v, omega, speed_max, yaw_rate_max, absolute, minimum, select)
    return v * scale, omega * scale, scale < 1.0


def clip_setpoint(
    v: Any,
    omega: Any,
    response: ResponseLike,
    minimum: Callable[[Any, Any], Any],
    maximum: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
) -> tuple[Any, Any]:
    """The setpoint as the vehicle takes it: each value clipped to its cap (``speed_max``,
    ``yaw_rate_max``; 0 = none), channel by channel, as Rover clips its desired speed and turn rate."""
    cap_v, cap_w = response.speed_max, response.yaw_rate_max
    v = select(cap_v > 0.0, minimum(maximum(v, -cap_v), cap_v), v)
    omega = select(cap_w > 0.0, minimum(maximum(omega, -cap_w), cap_w), omega)
    return v, omega


def speed_trim(
    trim: Any,
    asked: Any,
    speed: Any,
    dt: Any,
    response: ResponseLike,
    select: Callable[[Any, Any, Any], Any],
    some_trim: bool = True,
) -> Any:
    """The speed channel's trim (m/s) after ``dt`` s: :attr:`Response.speed_trim_time`'s integral.

    It integrates ``speed_gain * asked - speed`` (``speed`` the channel's mean over ``dt``)
    over ``speed_trim_time``; 0 where there is no trim. Written over ``select`` (floats:
    a scalar select; arrays of runs: ``np.where``) like the channel equations; ``some_trim``
    false says no run has a trim.
    """
    if not some_trim:
        return 0.0 * trim
    time = response.speed_trim_time
    has = time > 0.0
    return select(has, trim + (response.speed_gain * asked - speed) * dt / select(has, time, 1.0), 0.0 * trim)


SPEED_BIAS_TIME = 1.0
"""s: the memory of :class:`SpeedBias` (its sums forget with this time constant)."""
SPEED_BIAS_WINDOW = 0.3
"""s: how much of the sums' time :func:`speed_bias_estimate` needs before it gives a bias."""
SPEED_BIAS_LIMIT = 0.1
"""m/s: the largest bias :func:`speed_bias_estimate` gives (a larger one is a fault, not a bias)."""


def speed_bias_step(
    along: Any, reported: Any, elapsed: Any, v_prev: Any, dx: Any, dy: Any, theta_prev: Any, theta: Any,
    v: Any, dt: Any, memory: Any, exp: Callable[[Any], Any], cos: Callable[[Any], Any],
    sin: Callable[[Any], Any], wrap: Callable[[Any], Any],
) -> tuple[Any, Any, Any]:  # fmt: skip
    """One pose of :class:`SpeedBias`'s sums: (distance along the heading m, reported distance m, time s).

    ``dx, dy`` (m) is the pose's move since the previous one, ``dt`` (s) the time between them,
    ``theta_prev, theta`` (rad) their headings (the move is taken along their mean), ``v_prev,
    v`` (m/s) the forward speeds the vehicle reported with them (integrated by the trapezoid);
    every sum first forgets ``exp(-dt / memory)`` of itself.
    """
    keep = exp(-dt / memory)
    heading = theta_prev + 0.5 * wrap(theta - theta_prev)
    along = along * keep + dx * cos(heading) + dy * sin(heading)
    reported = reported * keep + 0.5 * (v_prev + v) * dt
    return along, reported, elapsed * keep + dt


def speed_bias_estimate(along: Any, reported: Any, elapsed: Any, window: Any, limit: Any) -> Any:
    """The bias (m/s) of :class:`SpeedBias`'s sums: 0 until they hold ``window`` s, within +-``limit``."""
    if elapsed < window:
        return 0.0 * along
    bias = (along - reported) / elapsed
    if bias > limit:
        return limit + 0.0 * bias
    if bias < -limit:
        return -limit + 0.0 * bias
    return bias


def speed_less_bias(v: Any, bias: Any, speed_max: Any) -> Any:
    """The speed to ask (m/s) for the pose to move at ``v``: ``v - bias``, within +-``speed_max``.

    The bias never turns a speed round (0 then), so a stop (``v`` 0) stays one.
    """
    out = v - bias
    if out * v <= 0.0:
        return 0.0 * out
    if out > speed_max:
        return speed_max + 0.0 * out
    if out < -speed_max:
        return -speed_max + 0.0 * out
    return out


class SpeedBias:
    """How much faster the pose moves than the speed the vehicle reports: live, m/s.

    ArduPilot Rover's speed loop closes on its estimator's velocity (the forward speed the
    vehicle reports), not on its position's derivative, and the two differ: on Rover SITL
    (issue 17) by -1 to +2.5 cm/s at 0.5 m/s, changing over seconds and with each turn, the
    position kept right by the GPS, the velocity not. A law that tracks the position then asks
    the speed loop for a speed it delivers by the bias too fast or too slow; asking ``v - bias``
    gives the position the speed the law asked. The estimate compares, pose by pose, the
    distance moved along the heading with the reported speed's integral over the same times
    (sums that forget in :data:`SPEED_BIAS_TIME`), so it needs no model of the vehicle's
    response: both are measured together.
    """

    def __init__(
        self,
        memory: float = SPEED_BIAS_TIME,
        window: float = SPEED_BIAS_WINDOW,
        limit: float = SPEED_BIAS_LIMIT,
    ) -> None:
        if not (memory > 0.0 and window >= 0.0 and limit >= 0.0):
            raise ValueError(
                f"SpeedBias needs memory > 0, window >= 0, limit >= 0; got {memory}, {window}, {limit}"
            )
        self.memory, self.window, self.limit = memory, window, limit
        self.reset()

    def reset(self) -> None:
        self._last: tuple[float, float, float, float, float] | None = None
        self.along = self.reported = self.elapsed = 0.0

    def update(self, t: float, x: float, y: float, theta: float, v: float) -> float:
        """The bias after a pose at ``t`` s (x, y m, theta rad, the reported forward speed v m/s)."""
        last = self._last
        if last is not None and t > last[0]:
            t0, x0, y0, theta0, v0 = last
            self.along, self.reported, self.elapsed = speed_bias_step(
                self.along, self.reported, self.elapsed, v0, x - x0, y - y0, theta0, theta, v, t - t0,
                self.memory, math.exp, math.cos, math.sin, wrap_angle,
            )  # fmt: skip
        if last is None or t > last[0]:
            self._last = (t, x, y, theta, v)
        return self.bias

    @property
    def bias(self) -> float:
        return float(speed_bias_estimate(self.along, self.reported, self.elapsed, self.window, self.limit))


def command_for(
    response: Response,
    v: float,
    omega: float,
    speed_now: float,
    v_ref: float,
    yaw_rate_max: float = 0.0,
    delivery_floor: float = 0.1,
    dv_ref: float = 0.0,
    domega_ref: float = 0.0,
) -> tuple[float, float]:
    """The setpoint (v, omega) to ask so that the vehicle delivers the law's (v, omega): the inverse response.

    First each channel's lag is fed forward: the reference's own rates ``dv_ref`` (m/s^2) and
    ``domega_ref`` (rad/s^2) times ``speed_lag`` and ``yaw_lag`` are added (a first-order lag
    then follows a ramp without falling behind; the dead time is the predictor's, the lag
    this). Then the speed is divided by ``speed_gain``; yaw rate divided by what the vehicle delivers at
    ``speed_now`` (the inverse of :func:`delivered_yaw_rate`'s gain and low-speed fall-off,
    never amplified beyond ``1 / (yaw_gain * delivery_floor)``), then bounded by
    ``yaw_rate_max`` (rad/s, 0 = none). Where the law asks a turn tighter than the vehicle can
    drive (``|omega| > |v| / turn_radius_min``), the speed is kept up to what the turn needs,
    but never above the reference's own speed ``v_ref`` (m/s), in the reference's direction
    when the law asks none: a car that slows down to turn only turns less.

    The equations are :func:`command_equations`'; this is their call on floats.
    """
    v_ask, omega_ask = command_equations(
        response, v, omega, speed_now, v_ref, yaw_rate_max, delivery_floor,
        abs, min, max, math.copysign, select_scalar, bool, dv_ref, domega_ref,
    )  # fmt: skip
    return float(v_ask), float(omega_ask)


def command_equations(
    response: ResponseLike,
    v: Any,
    omega: Any,
    speed_now: Any,
    v_ref: Any,
    yaw_rate_max: Any,
    delivery_floor: float,
    absolute: Callable[[Any], Any],
    minimum: Callable[[Any, Any], Any],
    maximum: Callable[[Any, Any], Any],
    copysign: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
    any_true: Callable[[Any], bool] = bool,
    dv_ref: Any = 0.0,
    domega_ref: Any = 0.0,
) -> tuple[Any, Any]:
    """:func:`command_for`'s equations, over the operations they are handed.

    Floats: ``abs``, ``min``, ``max``, ``math.copysign``, a scalar select (what
    :func:`command_for` passes); arrays of runs: ``np.abs``, ``np.minimum``, ``np.maximum``,
    ``np.copysign``, ``np.where``, ``np.any``, with the fields of ``response`` (and
    ``yaw_rate_max``, rad/s) arrays of shape (N,), 0 meaning "none" run by run. Returns the
    speed (m/s) and yaw rate (rad/s) to ask.
    """
    v = v + response.speed_lag * dv_ref  # each lag's feedforward: the reference's rates, a lag early
    omega = omega + response.yaw_lag * domega_ref
    v_ask = v / response.speed_gain
    fraction = response.yaw_gain
    full = response.yaw_full_speed
    if any_true(full > 0.0):
        delivered = maximum(minimum(absolute(speed_now) / select(full > 0.0, full, 1.0), 1.0), delivery_floor)
        fraction = fraction * select(full > 0.0, delivered, 1.0)
    omega_ask = omega / fraction
    if any_true(yaw_rate_max > 0.0):
        bounded = minimum(maximum(omega_ask, -yaw_rate_max), yaw_rate_max)
        omega_ask = select(yaw_rate_max > 0.0, bounded, omega_ask)
    radius = response.turn_radius_min
    if any_true(radius > 0.0):
        needed = minimum(absolute(omega) * radius, absolute(v_ref)) / response.speed_gain  # 0: no radius
        direction = select(v_ask != 0.0, v_ask, select(v_ref != 0.0, v_ref, 1.0))
        v_ask = select(absolute(v_ask) < needed, copysign(needed, direction), v_ask)
    return v_ask, omega_ask


class RoverPose(NamedTuple):
    """A pose and the body velocity the vehicle has there: m, m, rad, m/s, rad/s."""

    x: float
    y: float
    theta: float
    v: float
    omega: float


def compose_pose(
    base: tuple[Any, Any, Any],
    relative: tuple[Any, Any, Any],
    cos: Callable[[Any], Any] = math.cos,
    sin: Callable[[Any], Any] = math.sin,
) -> tuple[Any, Any, Any]:
    """``base`` followed by the motion ``relative`` (given in ``base``'s body frame): x, y, theta.

    Floats by default; arrays with ``cos=np.cos, sin=np.sin``.
    """
    x, y, theta = base
    dx, dy, dtheta = relative
    c, s = cos(theta), sin(theta)
    return x + c * dx - s * dy, y + s * dx + c * dy, theta + dtheta


def relative_pose(
    start: tuple[Any, Any, Any],
    end: tuple[Any, Any, Any],
    cos: Callable[[Any], Any] = math.cos,
    sin: Callable[[Any], Any] = math.sin,
) -> tuple[Any, Any, Any]:
    """The motion from ``start`` to ``end`` in ``start``'s body frame (inverse of compose_pose)."""
    x, y, theta = start
    ex, ey = end[0] - x, end[1] - y
    c, s = cos(theta), sin(theta)
    return c * ex + s * ey, -s * ex + c * ey, end[2] - theta


class _Segment(NamedTuple):
    """One internal sub-step of a :class:`RoverModel`: start time, pose, the sub-step's mean velocity."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


class RoverModel:
    """A vehicle that answers (speed, yaw rate) setpoints with a :class:`Response`.

    Parameters
    ----------
    x0, y0, theta0 : float
        Initial pose, m, m, rad.
    response : Response
    v0, omega0 : float
        Initial speed (m/s) and yaw-rate channel (rad/s); also the targets until the first
        setpoint acts.
    t0 : float
        The model's time at the initial pose, s.

    Notes
    -----
    :meth:`command` gives a setpoint at a time; :meth:`advance` moves the model to a later
    time under the setpoints given so far, each acting after its channel's dead time (the
    switching instants are hit exactly). ``record`` keeps the sub-steps for :meth:`pose_at`.
    """

    def __init__(
        self,
        x0: float,
        y0: float,
        theta0: float,
        response: Response | None = None,
        v0: float = 0.0,
        omega0: float = 0.0,
        t0: float = 0.0,
        record: float = 0.0,
    ) -> None:
        self.response = response if response is not None else Response()
        self.x = check_finite("RoverModel", "x0", x0)
        self.y = check_finite("RoverModel", "y0", y0)
        self.theta = check_finite("RoverModel", "theta0", theta0)
        self.t = check_finite("RoverModel", "t0", t0)
        self.v = check_finite("RoverModel", "v0", v0)
        self.w = check_finite("RoverModel", "omega0", omega0)
        self._targets = [self.v / self.response.speed_gain, self.w]  # speed asked, yaw channel
        self._trim = 0.0  # the speed channel's trim (Response.speed_trim_time), m/s
        self._limited = (self.v, self.w)  # each channel's rate-limited setpoint (setpoint_response)
        self._queues: tuple[deque[tuple[float, float]], deque[tuple[float, float]]] = (deque(), deque())
        self._keep = record
        self._history: deque[_Segment] = deque()
        self._segment_start = self.t

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.theta

    @property
    def velocity(self) -> tuple[float, float]:
        """Speed (m/s) and yaw rate delivered (rad/s) now."""
        return self.v, self._deliver(self.w, self.v)

    @property
    def state(self) -> RoverPose:
        v, omega = self.velocity
        return RoverPose(self.x, self.y, self.theta, v, omega)

    def release(self) -> None:
        """The vehicle's speed controller released (ArduPilot's HOLD, disarmed): its trim is reset,
        as Rover resets its speed controller's integrator when it is not run."""
        self._trim = 0.0

    def command(self, t: float, v: float, omega: float) -> None:
        """Give the setpoint (v m/s, omega rad/s CCW) at time t, after advancing the model to t."""
        check_finite("RoverModel.command", "v", v)
        check_finite("RoverModel.command", "omega", omega)
        self.advance(t)
        r = self.response
        v, omega = clip_setpoint(v, omega, r, min, max, select_scalar)
        self._queues[0].append((t + r.speed_dead_time, v))
        self._queues[1].append((t + r.yaw_dead_time, omega))

    def step(self, t: float, h: float, v: float, omega: float) -> None:
        """Give the setpoint at t and advance to t + h (the plant's calling convention)."""
        self.command(t, v, omega)
        self.advance(t + h)

    def advance(self, t: float) -> None:
        """Move the model to time t (s) under the setpoints given so far (a past time: nothing)."""
        check_finite("RoverModel.advance", "t", t)
        if t <= self.t:
            return
        h = t - self.t
        self._segment_start = self.t
        follow_dead_time(self.t, t, h, self._next_due, self._promote, self._advance, bool, min, select_scalar)
        self.t = t
        if self._keep > 0.0:
            horizon = t - self._keep
            while len(self._history) > 1 and self._history[1].t <= horizon:
                self._history.popleft()

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """The model's pose at a past time t (s), from the recorded sub-steps (exact arcs).

        Before the first recorded sub-step the model is taken to have moved as in it (it is
        extended back); at or after the model's time, the current pose. Needs ``record`` > 0
        (the seconds of history kept) at construction.
        """
        history = self._history
        if not history:
            return self.pose
        if t >= self.t:
            return self.pose
        i = max(0, bisect.bisect_right(history, t, key=lambda s: s.t) - 1)
        seg = history[i]
        dt = t - seg.t
        dx, dy = arc_displacement(seg.theta, seg.v * dt, seg.omega * dt)
        return seg.x + dx, seg.y + dy, seg.theta + seg.omega * dt

    # -- follow_dead_time's callbacks -------------------------------------------------

    def _next_due(self) -> float:
        speed, yaw = self._queues
        return min(speed[0][0] if speed else math.inf, yaw[0][0] if yaw else math.inf)

    def _promote(self, due: bool) -> None:
        speed, yaw = self._queues
        channel = 0 if speed and (not yaw or speed[0][0] <= yaw[0][0]) else 1
        self._targets[channel] = self._queues[channel].popleft()[1]

    def _advance(self, dt: float, moving: bool = True) -> None:
        r = self.response
        asked, wt = self._targets
        if not r.has_dynamics:
            vt = r.speed_gain * asked
            self.v, self.w, self._limited = vt, wt, (vt, wt)
            self._move(self._segment_start, vt, self._deliver(wt, vt), dt)
            self._segment_start += dt
            return
        n = max(1, math.ceil(dt / r.internal_step - 1e-9))
        sub = dt / n
        v, w, trim = self.v, self.w, self._trim
        (lv, lw), trimmed = self._limited, r.speed_trim_time > 0.0
        for i in range(n):
            lv, v_new, v_mean = _channel(lv, v, r.speed_gain * asked + trim, sub, r.speed_lag, r.accel_max)
            lw, w_new, w_mean = _channel(lw, w, wt, sub, r.yaw_lag, r.yaw_accel_max)
            self._move(self._segment_start + i * sub, v_mean, self._deliver(w_mean, v_mean), sub)
            if trimmed:
                trim = float(speed_trim(trim, asked, v_mean, sub, r, select_scalar))
            v, w = v_new, w_new
        self.v, self.w, self._trim, self._limited = v, w, trim, (lv, lw)
        self._segment_start += dt

    def _move(self, t: float, v: float, omega: float, dt: float) -> None:
        if self._keep > 0.0:
            self._history.append(_Segment(t, self.x, self.y, self.theta, v, omega))
        dx, dy = arc_displacement(self.theta, v * dt, omega * dt)
        self.x += dx
        self.y += dy
        self.theta += omega * dt

    def _deliver(self, channel: float, speed: float) -> float:
        return float(
            delivered_yaw_rate(channel, speed, self.response, abs, min, math.copysign, select_scalar)
        )


def setpoint_response(
    limited: Any,
    value: Any,
    target: Any,
    dt: Any,
    lag: Any,
    accel: Any,
    exp: Callable[[Any], Any],
    copysign: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
    some_lag: bool = True,
    some_accel: bool = True,
) -> tuple[Any, Any, Any]:
    """One channel of an autopilot over dt: its setpoint's rate limited, the channel lagging behind it.

    ArduPilot Rover limits the rate of the speed and the turn rate it *asks* its controllers
    (``ATC_ACCEL_MAX`` in ``AR_AttitudeControl::get_desired_speed_accel_limited``,
    ``ATC_STR_ACC_MAX`` on the desired turn rate), and the controller with the vehicle then
    lags behind that ramp. ``limited`` is the rate-limited setpoint (it moves towards
    ``target`` at ``accel`` at most: :func:`~.plant.wheel_response`'s limit alone, exact),
    ``value`` the channel, which follows the setpoint's mean over dt with the first-order
    ``lag`` (exact for a setpoint that holds, within O(dt^2) of a ramp's). With no lag the
    channel is the limited setpoint itself. A lag and a limit together thus delay a smooth
    setpoint by the lag alone, as on the vehicle; a limit on the channel's own rate
    (:func:`~.plant.wheel_response`, the wheels of :class:`~.plant.DiffDrivePlant`) would
    need a longer dead time to match a step and then delay everything by it.

    Written over the operations it is handed (floats or arrays of runs, as
    :func:`~.plant.wheel_response`). Returns the setpoint and the channel after dt, and the
    channel's mean over dt.
    """
    limited_new, limited_mean = wheel_response(
        limited, target, dt, lag, accel, exp, copysign, select, False, some_accel
    )
    if not some_lag:
        return limited_new, limited_new, limited_mean
    new, mean = wheel_response(value, limited_mean, dt, lag, accel, exp, copysign, select, True, False)
    has_lag = lag > 0.0
    return limited_new, select(has_lag, new, limited_new), select(has_lag, mean, limited_mean)


def _channel(
    limited: float, value: float, target: float, dt: float, lag: float, accel: float
) -> tuple[float, float, float]:
    return setpoint_response(
        limited, value, target, dt, lag, accel, math.exp, math.copysign, select_scalar, lag > 0.0, accel > 0.0
    )


class DelayPredictor:
    """Where the vehicle will be when a setpoint sent now starts to act: dead-time compensation.

    The classic Smith predictor, on poses. A :class:`RoverModel` of the vehicle's response with
    the shorter dead time taken out of both channels (the *lead* model) is driven by every
    setpoint sent; it is then the vehicle's own model shifted ahead in time by that dead
    time. The vehicle's motion from a pose measured at ``t_m`` to the instant ``now + D``
    (D the shorter dead time) is the lead model's motion from ``t_m - D`` to ``now``, all of
    it decided by setpoints already sent; :meth:`predict` puts that motion on the measured
    pose. Nothing here re-derives the kinematics: the model moves by the core's exact arcs.

    Parameters
    ----------
    response : Response
        The vehicle's measured response (the pose delay included).
    t0 : float
        Time of the first setpoint's slot, s (any clock, the caller's).
    v0, omega0 : float
        The vehicle's speed (m/s) and yaw rate (rad/s) at t0.
    """

    def __init__(self, response: Response, t0: float = 0.0, v0: float = 0.0, omega0: float = 0.0) -> None:
        lead, model = response.lead_model()
        self.response = response
        self.lead = lead
        self.horizon = response.prediction_horizon
        self._model = RoverModel(0.0, 0.0, 0.0, model, v0, omega0, t0, record=self.horizon + 1.0)

    def command(self, t: float, v: float, omega: float) -> None:
        """The setpoint (v m/s, omega rad/s CCW) sent at time t (s)."""
        self._model.command(t, v, omega)

    def velocity(self, now: float) -> tuple[float, float]:
        """The speed (m/s) and yaw rate (rad/s) the vehicle will have at ``now + lead``."""
        self._model.advance(now)
        return self._model.velocity

    def motion(self, measured_at: float, now: float) -> tuple[float, float, float]:
        """The vehicle's motion (dx, dy, dtheta in its own frame at ``measured_at``) until ``now + lead``."""
        model = self._model
        model.advance(now)
        return relative_pose(model.pose_at(measured_at - self.lead), model.pose)

    def predict(
        self, pose: tuple[float, float, float], measured_at: float, now: float
    ) -> tuple[float, float, float]:
        """The pose at ``now + lead`` from ``pose`` measured at ``measured_at`` (s: arrival - pose delay)."""
        return compose_pose(pose, self.motion(measured_at, now))


class ChannelAlignment:
    """Hold the quicker channel's command back so both channels have the slower one's dead time.

    The predictor is exact when both channels share one dead time: it then sees the whole loop
    delay and the law acts as on a vehicle without any. A rover's yaw rate usually answers
    sooner than its speed (DESIGN §8: 0.1 s against 0.25 s); this delay line sends, with each
    speed, the yaw rate the law asked ``speed_dead_time - yaw_dead_time`` earlier (or the other
    way round), and :attr:`response` is the vehicle as the predictor must then see it: a
    :class:`DelayPredictor` over it is given the commands that go *in* to :meth:`send`.

    Parameters
    ----------
    response : Response
    v0, omega0 : float
        What is sent for a channel until the law's first command is old enough.
    """

    def __init__(self, response: Response, v0: float = 0.0, omega0: float = 0.0) -> None:
        slow = max(response.speed_dead_time, response.yaw_dead_time)
        self.holds = (slow - response.speed_dead_time, slow - response.yaw_dead_time)
        self.response = replace(response, speed_dead_time=slow, yaw_dead_time=slow)
        self._outputs: deque[tuple[float, float, float]] = deque()
        self._initial = (v0, omega0)

    def send(self, t: float, v: float, omega: float) -> tuple[float, float]:
        """The law's command at time t (s) in; the command to send at t out (v m/s, omega rad/s)."""
        self._outputs.append((t, v, omega))
        longest = max(self.holds)
        while len(self._outputs) > 1 and self._outputs[1][0] <= t - longest + _ALIGN_TOLERANCE:
            self._outputs.popleft()
        return self._held(t, self.holds[0], 1, 0), self._held(t, self.holds[1], 2, 1)

    def _held(self, t: float, hold: float, column: int, channel: int) -> float:
        if hold == 0.0:
            return self._outputs[-1][column]
        chosen = self._initial[channel]
        for entry in self._outputs:
            if entry[0] > t - hold + _ALIGN_TOLERANCE:
                break
            chosen = entry[column]
        return chosen


_ALIGN_TOLERANCE = 1e-9
"""s: a command exactly one hold old counts as old enough."""
