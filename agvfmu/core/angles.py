"""The one angle-wrap helper every angle difference goes through."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["wrap_angle"]

_PI = math.pi
_TAU = math.tau


def wrap_angle(angle: Any) -> Any:
    """Wrap an angle (or a numpy array of angles) to the interval (-pi, pi].

    Parameters
    ----------
    angle : float or numpy.ndarray
        Angle in rad, any magnitude (integrated headings grow without bound).

    Returns
    -------
    float or numpy.ndarray
        The same angle modulo 2 pi, in (-pi, pi]. An angle of exactly -pi maps to +pi.

    Notes
    -----
    An angle already in range is returned unchanged (so small errors keep full precision);
    others are reduced with ``%``, the same floor modulo for floats and numpy arrays, so both
    give the same result bit for bit.
    """
    if hasattr(angle, "__array__") and not isinstance(angle, float):
        import numpy as np

        inside = (angle > -_PI) & (angle <= _PI)
        return np.where(inside, angle, _wrap_outside(angle))
    if -_PI < angle <= _PI:
        return angle
    return _wrap_outside(angle)


def _wrap_outside(angle: Any) -> Any:
    wrapped = _PI - (_PI - angle) % _TAU
    # the modulo can round up to exactly 2 pi for a tiny negative argument
    return wrapped + _TAU * (wrapped <= -_PI)
