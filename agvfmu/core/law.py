"""Tracking error, the backstepping law and its Lyapunov function (the paper's eq. 2-4 and 8-15, corrected).

Every function here takes Python floats (one vehicle) or numpy arrays of one shape (a batch,
broadcast element-wise) and returns the same kind. The equations of the law live once, in
:func:`law_equations`, written over the elementary functions it is handed; the public
functions hand it :mod:`math` for floats and numpy for arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

from .angles import wrap_angle
from .kinematics import saturate_wheel_speeds, wheel_speeds
from .params import GainsLike, VehicleLike

__all__ = [
    "TrackingError",
    "Command",
    "ReferenceSample",
    "TrackerOutput",
    "tracking_error",
    "law_equations",
    "error_equations",
    "backstepping_command",
    "lyapunov",
    "lyapunov_rate",
    "track",
]

Fn = Callable[[Any], Any]

_SIN, _COS, _SQRT = math.sin, math.cos, math.sqrt


class TrackingError(NamedTuple):
    """Pose error in the robot frame (paper eq. 2): x_e, y_e in m, theta_e in rad, (-pi, pi]."""

    x_e: Any
    y_e: Any
    theta_e: Any


class Command(NamedTuple):
    """Body velocity command: forward speed v in m/s, yaw rate omega in rad/s (CCW positive)."""

    v: Any
    omega: Any


class ReferenceSample(NamedTuple):
    """The reference at one instant: pose (m, m, rad), v_r m/s, omega_r rad/s and their rates."""

    x: Any
    y: Any
    theta: Any
    v: Any
    omega: Any
    dv: Any
    domega: Any


class TrackerOutput(NamedTuple):
    """Everything one tracker evaluation produces (the AGVTracker FMU's outputs)."""

    omega_left: Any
    omega_right: Any
    v_cmd: Any
    omega_cmd: Any
    x_e: Any
    y_e: Any
    theta_e: Any
    saturated: Any


def _is_array(*values: Any) -> bool:
    return any(hasattr(v, "__array__") and not isinstance(v, float) for v in values)


def _elementary(*values: Any) -> tuple[Fn, Fn, Fn]:
    """(sin, cos, sqrt) suited to the values: math for floats, numpy for arrays."""
    if _is_array(*values):
        import numpy as np

        return np.sin, np.cos, np.sqrt
    return math.sin, math.cos, math.sqrt


def tracking_error(x: Any, y: Any, theta: Any, x_r: Any, y_r: Any, theta_r: Any) -> TrackingError:
    """Pose error of the robot against the reference, in the robot frame (paper eq. 2).

    Parameters
    ----------
    x, y, theta : float or numpy.ndarray
        Measured pose in the world frame: m, m, rad (any multiple of 2 pi).
    x_r, y_r, theta_r : float or numpy.ndarray
        Reference pose in the world frame: m, m, rad (any multiple of 2 pi).

    Returns
    -------
    TrackingError
        ``x_e`` ahead of the robot, ``y_e`` to its left, ``theta_e = wrap(theta_r - theta)``.
        Headings are wrapped before use, so ``theta + 2 pi n`` gives the same error.
    """
    sin, cos, _ = _elementary(x, y, theta, x_r, y_r, theta_r)
    x_e, y_e = error_equations(x_r - x, y_r - y, wrap_angle(theta), sin, cos)
    return TrackingError(x_e, y_e, wrap_angle(theta_r - theta))


def error_equations(dx: Any, dy: Any, heading: Any, sin: Fn, cos: Fn) -> tuple[Any, Any]:
    """The world-to-robot rotation of the position error (paper eq. 2), written once.

    ``dx, dy`` = reference minus robot position (m), ``heading`` = the robot's wrapped heading.
    """
    c = cos(heading)
    s = sin(heading)
    return c * dx + s * dy, c * dy - s * dx


def law_equations(
    x_e: Any,
    y_e: Any,
    theta_e: Any,
    v_r: Any,
    omega_r: Any,
    dv_r: Any,
    domega_r: Any,
    k1: Any,
    k2: Any,
    k3: Any,
    k4: Any,
    sin: Fn,
    cos: Fn,
    sqrt: Fn,
) -> tuple[Any, Any, Any]:
    """The backstepping law (paper eq. 4, 8-15, corrected), in evaluation order: the one place it lives.

    Written over the elementary functions it is given, so that ``math`` evaluates it for one
    vehicle, numpy for a batch and a symbolic package symbolically.

    Returns
    -------
    (v, omega, xbar_e)
        Forward speed m/s, yaw rate rad/s and the virtual error xbar_e m (paper eq. 4).
    """
    half_c = cos(0.5 * theta_e)
    half_s = sin(0.5 * theta_e)
    sin_e = sin(theta_e)
    omega = omega_r + 2.0 * k3 * v_r * y_e * half_c + k4 * half_s
    dtheta_e = omega_r - omega
    dy_e = v_r * sin_e - omega * x_e
    domega = (
        domega_r
        + 2.0 * k3 * (dy_e * v_r + y_e * dv_r) * half_c
        - k3 * v_r * y_e * half_s * dtheta_e
        + 0.5 * k4 * half_c * dtheta_e
    )
    # s(w) = sin(arctan w) = w / sqrt(1 + w^2); c(w) / (1 + w^2) = (1 + w^2)^(-3/2)
    one_w2 = 1.0 + omega * omega
    root = sqrt(one_w2)
    s_w = omega / root
    xbar_e = x_e - k1 * s_w * y_e
    v = (
        v_r * cos(theta_e)
        + k1 * s_w * (omega * x_e - v_r * sin_e)
        - k1 * domega * y_e / (one_w2 * root)
        + k2 * xbar_e
    )
    return v, omega, xbar_e


def backstepping_command(error: TrackingError, reference: ReferenceSample, gains: GainsLike) -> Command:
    """Velocity command of the backstepping law for one error (or a batch of them).

    Parameters
    ----------
    error : TrackingError
        From :func:`tracking_error`.
    reference : ReferenceSample
        Reference inputs v_r (m/s), omega_r (rad/s) and their rates dv_r (m/s^2), domega_r
        (rad/s^2); the pose fields are not used here.
    gains : Gains
        k1..k4 > 0.
    """
    x_e, y_e, theta_e = error
    v_r, omega_r = reference.v, reference.omega
    # the dispatch costs more than the law itself on floats: take plain floats the short way
    if type(x_e) is type(y_e) is type(theta_e) is type(v_r) is type(omega_r) is float:
        sin, cos, sqrt = _SIN, _COS, _SQRT
    else:
        sin, cos, sqrt = _elementary(x_e, y_e, theta_e, v_r, omega_r)
    v, omega, _ = law_equations(
        x_e, y_e, theta_e,
        v_r, omega_r, reference.dv, reference.domega,
        gains.k1, gains.k2, gains.k3, gains.k4,
        sin, cos, sqrt,
    )  # fmt: skip
    return Command(v, omega)


def lyapunov(error: TrackingError, omega: Any, gains: GainsLike) -> Any:
    """Lyapunov function of the closed loop (paper eq. 8, "ybar" read as y_e).

    ``V = xbar_e^2/2 + y_e^2/2 + (2/k3) (1 - cos(theta_e/2))`` with
    ``xbar_e = x_e - k1 sin(arctan omega) y_e`` and ``omega`` the commanded yaw rate.
    """
    x_e, y_e, theta_e = error
    sin, cos, sqrt = _elementary(x_e, y_e, theta_e, omega)
    xbar_e = x_e - gains.k1 * omega / sqrt(1.0 + omega * omega) * y_e
    return 0.5 * xbar_e**2 + 0.5 * y_e**2 + 2.0 / gains.k3 * (1.0 - cos(0.5 * theta_e))


def lyapunov_rate(error: TrackingError, omega: Any, gains: GainsLike) -> Any:
    """dV/dt along the closed loop with the kinematic model (paper eq. 8, corrected), <= 0.

    ``-k2 xbar_e^2 - k1 omega s(omega) y_e^2 - (k4/k3) sin^2(theta_e/2)``.
    """
    x_e, y_e, theta_e = error
    sin, cos, sqrt = _elementary(x_e, y_e, theta_e, omega)
    s_w = omega / sqrt(1.0 + omega * omega)
    xbar_e = x_e - gains.k1 * s_w * y_e
    return (
        -gains.k2 * xbar_e**2
        - gains.k1 * omega * s_w * y_e**2
        - gains.k4 / gains.k3 * sin(0.5 * theta_e) ** 2
    )


def track(
    reference: ReferenceSample, x: Any, y: Any, theta: Any, gains: GainsLike, vehicle: VehicleLike
) -> TrackerOutput:
    """One evaluation of the tracker: error, law, wheel speeds and the wheel-speed limit.

    This is the single entry point the FMU slave, the co-simulation and the MAVLink gateway
    use. ``v_cmd`` and ``omega_cmd`` are what the law asks for; ``omega_left`` and
    ``omega_right`` are what is applied, scaled by one factor when ``vehicle.wheel_speed_max``
    is set and exceeded (``saturated`` then is true), which keeps the curvature.
    """
    error = tracking_error(x, y, theta, reference.x, reference.y, reference.theta)
    command = backstepping_command(error, reference, gains)
    left, right = wheel_speeds(command.v, command.omega, vehicle)
    left, right, saturated = saturate_wheel_speeds(left, right, vehicle.wheel_speed_max)
    return TrackerOutput(
        left, right, command.v, command.omega, error.x_e, error.y_e, error.theta_e, saturated
    )
