"""Differential-drive kinematics (unicycle driven by two wheels).

v = r (w_R + w_L) / 2, omega = r (w_R - w_L) / b; the inverse gives the wheel speeds. For a
body velocity held constant over a time h the pose moves along an exact arc, computed here in
a form that stays exact and well conditioned as the turn goes to zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from .params import VehicleLike

__all__ = [
    "wheel_speeds",
    "body_velocity",
    "saturate_wheel_speeds",
    "saturation_equations",
    "select_scalar",
    "sinc",
    "arc_displacement",
]

_SERIES_BELOW = 1e-4  # |x| below which sin(x)/x is taken from its series (error < 1e-28)


def wheel_speeds(v: Any, omega: Any, vehicle: VehicleLike) -> tuple[Any, Any]:
    """Wheel speeds (omega_left, omega_right) in rad/s for body speed v m/s and yaw rate omega rad/s."""
    half_turn = 0.5 * omega * vehicle.track_width
    return (v - half_turn) / vehicle.wheel_radius, (v + half_turn) / vehicle.wheel_radius


def body_velocity(omega_left: Any, omega_right: Any, vehicle: VehicleLike) -> tuple[Any, Any]:
    """Body speed v in m/s and yaw rate omega in rad/s from the wheel speeds in rad/s."""
    r = vehicle.wheel_radius
    return 0.5 * r * (omega_right + omega_left), r * (omega_right - omega_left) / vehicle.track_width


def saturation_equations(
    omega_left: Any,
    omega_right: Any,
    limit: Any,
    absolute: Callable[[Any], Any],
    maximum: Callable[[Any, Any], Any],
    select: Callable[[Any, Any, Any], Any],
) -> tuple[Any, Any, Any]:
    """The wheel-speed limit, written once over the operations it is handed.

    ``select(condition, a, b)`` is a if condition else b (element-wise for arrays, a Piecewise
    symbolically); the native tracker's C is generated from this function.
    """
    peak = maximum(absolute(omega_left), absolute(omega_right))
    saturated = (limit > 0.0) & (peak > limit)
    scale = select(saturated, limit / select(saturated, peak, 1.0), 1.0)
    return omega_left * scale, omega_right * scale, saturated


def select_scalar(condition: Any, a: Any, b: Any) -> Any:
    """``a if condition else b``: the scalar ``select`` the equation functions are handed."""
    return a if condition else b


def saturate_wheel_speeds(omega_left: Any, omega_right: Any, limit: Any) -> tuple[Any, Any, Any]:
    """Scale both wheel speeds by one factor so neither exceeds ``limit`` (rad/s).

    The common factor keeps the ratio of the wheels and so the commanded curvature.
    ``limit`` = 0 means no limit.

    Returns
    -------
    (omega_left, omega_right, saturated)
        ``saturated`` is true (element-wise for arrays) where the limit acted.
    """
    if hasattr(omega_left, "__array__") or hasattr(limit, "__array__"):
        import numpy as np

        return saturation_equations(omega_left, omega_right, limit, np.abs, np.maximum, np.where)
    return saturation_equations(omega_left, omega_right, limit, abs, max, select_scalar)


def sinc(x: Any) -> Any:
    """sin(x)/x, with the removable singularity at 0 taken care of (floats and arrays)."""
    if hasattr(x, "__array__"):
        import numpy as np

        small = np.abs(x) < _SERIES_BELOW
        safe = np.where(small, 1.0, x)
        x2 = x * x
        return np.where(small, 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0), np.sin(safe) / safe)
    if abs(x) < _SERIES_BELOW:
        x2 = x * x
        return 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0)
    return math.sin(x) / x


def arc_displacement(theta: Any, distance: Any, turn: Any) -> tuple[Any, Any]:
    """World-frame displacement (dx, dy) along an arc of given length and total heading change.

    Parameters
    ----------
    theta : float or numpy.ndarray
        Heading at the start of the arc, rad.
    distance : float or numpy.ndarray
        Signed arc length, m (v h for a speed v held over h).
    turn : float or numpy.ndarray
        Heading change over the arc, rad (omega h); 0 gives a straight line.

    Notes
    -----
    Exact: the chord of an arc of length s and turn phi has length s sinc(phi/2) and points
    along theta + phi/2.
    """
    half = 0.5 * turn
    chord = distance * sinc(half)
    if hasattr(chord, "__array__"):
        import numpy as np

        return chord * np.cos(theta + half), chord * np.sin(theta + half)
    return chord * math.cos(theta + half), chord * math.sin(theta + half)
