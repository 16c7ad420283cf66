"""An AGV plant: a unicycle driven by two wheel speeds, with optional vehicle-response effects.

The ideal plant (all options off) applies each wheel-speed command as a zero-order hold and
advances the pose along the exact arc, so a step of any size is exact. The options model what
a real vehicle shows (measured on ArduPilot Rover's simulator: about 0.25 s dead time, about
1 m/s^2, 0.1-0.3 s lags):

* ``wheel_speed_max``: each motor saturates on its own at +-limit (rad/s);
* ``dead_time``: a command acts ``dead_time`` seconds after it is given; until the first one
  acts, the wheels keep their initial speeds;
* ``wheel_lag``: first-order lag of each wheel towards its command (time constant, s);
* ``wheel_accel_max``: limit on each wheel's angular acceleration (rad/s^2);
* noise: seeded Gaussian noise on the measured pose (the true pose is kept apart).

With a lag or an acceleration limit the plant integrates on an internal grid of at most
``internal_step`` seconds. What is exact and what is not:

* the wheel speeds at the sub-step ends, and their means over each sub-step, are exact for the
  lag alone and for the acceleration limit alone; when both act, the lag's move is clipped to
  the limit's, an approximation (measured: within 3e-8 rad/s of a 1e-6 s grid at the default
  1e-3 s, within 1e-8 at 1e-4 s, over 2 s of commands that switch);
* the pose is approximated: each sub-step moves it along the exact arc of constant v and
  omega taken from the sub-step's mean wheel speeds, which is exact only while the curvature
  is constant (a straight line, or both wheels moving in proportion); otherwise the error is
  second order in the sub-step (measured: 7e-8 m after 2 s of a turning command with a 0.3 s
  lag at 1e-3 s, 7e-10 m at 1e-4 s, against a 1e-6 s grid).

Dead-time switching instants are always hit exactly (:func:`follow_dead_time`, which the
batch plant runs too).
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from math import isfinite
from typing import Any

from .kinematics import arc_displacement, body_velocity, select_scalar, wheel_speeds
from .params import Vehicle, check_finite

__all__ = ["PlantOptions", "DiffDrivePlant", "wheel_response", "follow_dead_time", "pose_noise"]


@dataclass(frozen=True, slots=True)
class PlantOptions:
    """Vehicle-response options of :class:`DiffDrivePlant`; the defaults give the ideal plant.

    Attributes
    ----------
    wheel_speed_max : float
        Motor limit on each wheel, rad/s (0 = none).
    wheel_accel_max : float
        Limit on each wheel's angular acceleration, rad/s^2 (0 = none). A vehicle
        acceleration a (m/s^2) is a / wheel_radius here.
    wheel_lag : float
        Time constant of the first-order wheel-speed lag, s (0 = none).
    dead_time : float
        Delay between a wheel command and its action, s (0 = none).
    v0, omega0 : float
        Initial body speed (m/s) and yaw rate (rad/s), i.e. the initial wheel speeds.
    noise_position_std, noise_heading_std : float
        Standard deviation of the measurement noise on x, y (m) and theta (rad).
    noise_seed : int
        Seed of the noise generator.
    internal_step : float
        Largest internal integration step with wheel dynamics on, s.
    """

    wheel_speed_max: float = 0.0
    wheel_accel_max: float = 0.0
    wheel_lag: float = 0.0
    dead_time: float = 0.0
    v0: float = 0.0
    omega0: float = 0.0
    noise_position_std: float = 0.0
    noise_heading_std: float = 0.0
    noise_seed: int = 0
    internal_step: float = 1e-3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = check_finite("PlantOptions", f.name, getattr(self, f.name))
            if f.name not in ("v0", "omega0") and value < 0.0:
                raise ValueError(f"PlantOptions.{f.name} must be >= 0, got {value!r}")
        if self.internal_step <= 0.0:
            raise ValueError(f"PlantOptions.internal_step must be > 0, got {self.internal_step!r}")
        if int(self.noise_seed) != self.noise_seed:
            raise ValueError(f"PlantOptions.noise_seed must be an integer, got {self.noise_seed!r}")

    @property
    def has_wheel_dynamics(self) -> bool:
        return self.wheel_lag > 0.0 or self.wheel_accel_max > 0.0


def wheel_response(
    w: Any,
    target: Any,
    dt: Any,
    lag: Any,
    accel: Any,
    exp: Callable[[Any], Any],
    copysign: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
    some_lag: bool = True,
    some_accel: bool = True,
) -> tuple[Any, Any]:
    """A wheel's speed after dt and its mean over dt, moving from w towards target: written once.

    First-order lag of time constant ``lag`` (0 = none) and angular-acceleration limit ``accel``
    (0 = none), exact for either alone; when both act, the lag's move is clipped to the
    limit's (an approximation that shrinks with dt). Written over ``exp``,
    ``copysign`` and ``select(condition, a, b)``, so :class:`DiffDrivePlant` evaluates it on
    floats and the batch simulator on arrays (``np.where``). ``some_lag`` / ``some_accel``
    false say that no element has a lag / a limit, so that case is skipped.
    """
    safe_dt = select(dt > 0.0, dt, 1.0)
    has_lag, has_accel = lag > 0.0, accel > 0.0
    step = accel * dt
    new, mean = target, target
    if some_accel:  # acceleration limit alone
        gap = target - w
        reach = abs(gap) / select(has_accel, accel, 1.0)
        ramping = reach >= dt
        ramp_new = w + copysign(step, gap)
        acc_new = select(ramping, ramp_new, target)
        acc_mean = select(
            ramping, 0.5 * (w + ramp_new), (0.5 * (w + target) * reach + target * (dt - reach)) / safe_dt
        )
        new, mean = select(has_accel, acc_new, new), select(has_accel, acc_mean, mean)
    if some_lag:  # lag (and a limit on top of it)
        decay = exp(-dt / select(has_lag, lag, 1.0))
        lag_new = target + (w - target) * decay
        lag_mean = target + (w - target) * lag / safe_dt * (1.0 - decay)
        if some_accel:
            clipped = has_accel & (abs(lag_new - w) > step)
            clip_new = w + copysign(step, lag_new - w)
            lag_new, lag_mean = (
                select(clipped, clip_new, lag_new),
                select(clipped, 0.5 * (w + clip_new), lag_mean),
            )
        new, mean = select(has_lag, lag_new, new), select(has_lag, lag_mean, mean)
    return new, mean


DEAD_TIME_TOLERANCE = 1e-9
"""Relative tolerance (of the step h) within which a command counts as acting at an instant."""


def follow_dead_time(
    start: Any,
    end: Any,
    h: Any,
    next_due: Callable[[], Any],
    promote: Callable[[Any], None],
    advance: Callable[[Any, Any], None],
    any_true: Callable[[Any], bool],
    minimum: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
) -> None:
    """Split a step at the instants where delayed commands start to act: the dead-time schedule.

    From ``start`` to ``end`` (s, a step of length ``h``), every command whose acting time is
    reached (within :data:`DEAD_TIME_TOLERANCE` h) becomes the wheels' target, in order, and
    the wheels advance towards the current target segment by segment, each segment ending at
    the step's end or at the next acting time, whichever is first. A step thus hits every
    switching instant exactly, however many fall inside it.

    Written once over the operations it is handed, as :func:`wheel_response` is, so
    :class:`DiffDrivePlant` runs it on floats (``bool``, ``min``, ``select_scalar``) and the
    batch plant on arrays of runs (``np.any``, ``np.minimum``, ``np.where``; a run whose step
    is done waits, masked, while the others finish theirs). It holds no state and does
    nothing itself: the queue of commands lives behind the three callbacks.

    Parameters
    ----------
    start, end : float or numpy.ndarray
        The step's start and end times, s.
    h : float
        The step's length, s (it scales the tolerance).
    next_due : callable
        ``next_due()``: acting time of the earliest command that is not yet the target, s
        (``inf`` where there is none).
    promote : callable
        ``promote(mask)``: make that command the target where ``mask`` is true.
    advance : callable
        ``advance(dt, mask)``: move the wheels and the pose by ``dt`` seconds towards the
        current target where ``mask`` is true.
    any_true, minimum, select : callable
        ``any``, element-wise ``min`` and ``select(condition, a, b)`` of the number type.
    """
    tol = DEAD_TIME_TOLERANCE * h
    s = start
    while True:
        due_at = next_due()
        due = due_at <= s + tol
        if any_true(due):
            promote(due)
            continue
        moving = s < end - tol
        if not any_true(moving):
            return
        until = select(moving, minimum(end, due_at), s)
        advance(until - s, moving)
        s = until


def pose_noise(rng: random.Random, options: PlantOptions) -> tuple[float, float, float]:
    """One draw of the measurement noise on x, y (m) and theta (rad) of the options' std.

    Drawn (x, y, theta, in that order) only when the options have noise, so a noise-free
    plant leaves the generator untouched; (0, 0, 0) otherwise.
    """
    if options.noise_position_std > 0.0 or options.noise_heading_std > 0.0:
        g = rng.gauss
        return (
            g(0.0, options.noise_position_std),
            g(0.0, options.noise_position_std),
            g(0.0, options.noise_heading_std),
        )
    return (0.0, 0.0, 0.0)


def _wheel_response(w: float, target: float, dt: float, lag: float, accel: float) -> tuple[float, float]:
    return wheel_response(
        w, target, dt, lag, accel, math.exp, math.copysign, select_scalar, lag > 0.0, accel > 0.0
    )


class DiffDrivePlant:
    """Differential-drive AGV plant (true pose, wheel speeds, measured pose).

    Parameters
    ----------
    x0, y0, theta0 : float
        Initial pose, m, m, rad.
    vehicle : Vehicle
        Wheel radius and track width (its ``wheel_speed_max`` is the tracker's, not used here).
    options : PlantOptions
        Vehicle-response options.

    Notes
    -----
    Time is given by the caller on every :meth:`step` (the communication point), never
    accumulated here. The heading is integrated and grows without bound.
    """

    def __init__(
        self, x0: float, y0: float, theta0: float, vehicle: Vehicle, options: PlantOptions | None = None
    ) -> None:
        self.vehicle = vehicle
        self.options = options if options is not None else PlantOptions()
        self.x = check_finite("DiffDrivePlant", "x0", x0)
        self.y = check_finite("DiffDrivePlant", "y0", y0)
        self.theta = check_finite("DiffDrivePlant", "theta0", theta0)
        left, right = wheel_speeds(self.options.v0, self.options.omega0, vehicle)
        self.wheels = (left, right)
        self._target = (left, right)
        self._pending: deque[tuple[float, float, float]] = deque()
        self._rng = random.Random(int(self.options.noise_seed))
        self._noise = (0.0, 0.0, 0.0)
        self._sample_noise()

    # -- measurement --------------------------------------------------------------------

    def _sample_noise(self) -> None:
        self._noise = pose_noise(self._rng, self.options)

    @property
    def measured_pose(self) -> tuple[float, float, float]:
        """Pose as a sensor reports it (true pose plus this instant's noise), m, m, rad."""
        nx, ny, nth = self._noise
        return self.x + nx, self.y + ny, self.theta + nth

    @property
    def velocity(self) -> tuple[float, float]:
        """Body speed (m/s) and yaw rate (rad/s) of the wheels' current speeds."""
        return body_velocity(self.wheels[0], self.wheels[1], self.vehicle)

    # -- dynamics -----------------------------------------------------------------------

    def step(self, t: float, h: float, omega_left: float, omega_right: float) -> None:
        """Advance from time t to t + h with the wheel commands (rad/s) given at t.

        Raises
        ------
        ValueError
            For a step h <= 0 or a non-finite value; the plant is left unchanged.
        """
        if not (type(t) is type(h) is type(omega_left) is type(omega_right) is float) or not isfinite(
            t + h + omega_left + omega_right
        ):  # the slow path names what is wrong (the fast one is taken on every normal step)
            for name, value in (("t", t), ("h", h), ("omega_left", omega_left), ("omega_right", omega_right)):
                check_finite("DiffDrivePlant.step", name, value)
            t, h, omega_left, omega_right = float(t), float(h), float(omega_left), float(omega_right)
        if not h > 0.0:
            raise ValueError(f"DiffDrivePlant.step: h must be > 0, got {h!r}")
        left, right = omega_left, omega_right
        o = self.options
        limit = o.wheel_speed_max
        if limit > 0.0:
            left = min(max(left, -limit), limit)
            right = min(max(right, -limit), limit)
        self._pending.append((t + o.dead_time, left, right))
        follow_dead_time(t, t + h, h, self._next_due, self._promote, self._advance, bool, min, select_scalar)
        self._sample_noise()

    def _next_due(self) -> float:
        return self._pending[0][0] if self._pending else math.inf

    def _promote(self, due: bool) -> None:
        _, left, right = self._pending.popleft()
        self._target = (left, right)

    def _advance(self, dt: float, moving: bool = True) -> None:
        o = self.options
        if not o.has_wheel_dynamics:
            self.wheels = self._target
            self._move(self.wheels[0], self.wheels[1], dt)
            return
        n = max(1, math.ceil(dt / o.internal_step - 1e-9))
        sub = dt / n
        (wl, wr), (tl, tr) = self.wheels, self._target
        for _ in range(n):
            wl, ml = _wheel_response(wl, tl, sub, o.wheel_lag, o.wheel_accel_max)
            wr, mr = _wheel_response(wr, tr, sub, o.wheel_lag, o.wheel_accel_max)
            self._move(ml, mr, sub)
        self.wheels = (wl, wr)

    def _move(self, left: float, right: float, dt: float) -> None:
        v, omega = body_velocity(left, right, self.vehicle)
        dx, dy = arc_displacement(self.theta, v * dt, omega * dt)
        self.x += dx
        self.y += dy
        self.theta += omega * dt

    # -- state (for FMU state get/set and serialization) --------------------------------

    def get_state(self) -> dict[str, Any]:
        """Everything that evolves, as plain JSON-able data."""
        version, internal, gauss_next = self._rng.getstate()
        return {
            "pose": [self.x, self.y, self.theta],
            "wheels": list(self.wheels),
            "target": list(self._target),
            "pending": [list(p) for p in self._pending],
            "noise": list(self._noise),
            "rng": [version, list(internal), gauss_next],
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned."""
        self.x, self.y, self.theta = (float(v) for v in state["pose"])
        self.wheels = (float(state["wheels"][0]), float(state["wheels"][1]))
        self._target = (float(state["target"][0]), float(state["target"][1]))
        self._pending = deque((float(a), float(b), float(c)) for a, b, c in state["pending"])
        self._noise = tuple(float(v) for v in state["noise"])  # type: ignore[assignment]
        version, internal, gauss_next = state["rng"]
        self._rng.setstate((version, tuple(internal), gauss_next))
