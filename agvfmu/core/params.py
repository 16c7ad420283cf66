"""Validated configuration data: gains and vehicle geometry.

Configuration is data: every field is checked when the object is made, and a bad value
raises :class:`ValueError` naming the field, so nothing downstream ever sees it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Protocol

__all__ = [
    "Gains", "Vehicle", "PAPER_LINEAR_GAINS", "PAPER_CIRCLE_GAINS", "DEFAULT_GAINS", "FIELD_GAINS",
    "check_finite", "GainsLike", "VehicleLike",
]  # fmt: skip


def check_finite(owner: str, name: str, value: float) -> float:
    """Return ``value`` as a float, or raise ValueError naming ``owner.name``."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    return number


def _check_positive(owner: str, name: str, value: float) -> None:
    if check_finite(owner, name, value) <= 0.0:
        raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class Gains:
    """Gains of the backstepping law (paper eq. 8-15, see agvfmu.core.law); all strictly positive.

    Attributes
    ----------
    k1 : float
        Weight of the virtual error ``xbar_e = x_e - k1 sin(arctan omega) y_e``.
    k2 : float
        Convergence rate of ``xbar_e``, 1/s.
    k3 : float
        Weight of the heading term of the Lyapunov function.
    k4 : float
        Heading-error feedback, rad/s.
    """

    k1: float
    k2: float
    k3: float
    k4: float

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_positive("Gains", f.name, getattr(self, f.name))
            object.__setattr__(self, f.name, float(getattr(self, f.name)))


@dataclass(frozen=True, slots=True)
class Vehicle:
    """Differential-drive geometry and the tracker's wheel-speed limit.

    Attributes
    ----------
    wheel_radius : float
        Wheel radius r, m (> 0).
    track_width : float
        Distance b between the two wheels, m (> 0).
    wheel_speed_max : float
        Largest wheel speed the tracker commands, rad/s; 0 means no limit. When a command
        exceeds it, both wheels are scaled by one factor so the curvature is kept.
    """

    wheel_radius: float = 0.1
    track_width: float = 0.5
    wheel_speed_max: float = 0.0

    def __post_init__(self) -> None:
        _check_positive("Vehicle", "wheel_radius", self.wheel_radius)
        _check_positive("Vehicle", "track_width", self.track_width)
        if check_finite("Vehicle", "wheel_speed_max", self.wheel_speed_max) < 0.0:
            raise ValueError(
                f"Vehicle.wheel_speed_max must be >= 0 (0 = no limit), got {self.wheel_speed_max!r}"
            )
        for f in fields(self):
            object.__setattr__(self, f.name, float(getattr(self, f.name)))


class GainsLike(Protocol):
    """What the law reads of a :class:`Gains`: k1..k4, floats, or arrays of runs (the batch's gains)."""

    @property
    def k1(self) -> Any: ...
    @property
    def k2(self) -> Any: ...
    @property
    def k3(self) -> Any: ...
    @property
    def k4(self) -> Any: ...


class VehicleLike(Protocol):
    """What the kinematics and the tracker read of a :class:`Vehicle`: floats, or arrays of runs
    (the batch's vehicles)."""

    @property
    def wheel_radius(self) -> Any: ...
    @property
    def track_width(self) -> Any: ...
    @property
    def wheel_speed_max(self) -> Any: ...


PAPER_LINEAR_GAINS = Gains(k1=3.0, k2=3.0, k3=10.0, k4=4.0)
"""Gains of the paper's "linear" experiment (section 5.1)."""

PAPER_CIRCLE_GAINS = Gains(k1=1.4, k2=1.4, k3=25.0, k4=5.0)
"""Gains of the paper's circle experiment (section 5.2)."""

DEFAULT_GAINS = PAPER_CIRCLE_GAINS
"""The gains every tool starts from when none are given: the paper's circle gains."""

FIELD_GAINS = Gains(
    k1=0.15564071056714784, k2=0.43469636592526506, k3=2.277454294839821, k4=3.897165260293645
)
"""The gains the MAVLink gateway drives a vehicle with when none are given: tuned by ``agvfmu tune
models/tuning/field-family.toml`` (the command is in that file) over nine vehicle responses (dead
times 0-0.35 s, lags 0-0.3 s, 0.5-2 m/s^2, a car-like frame) on the warehouse route at 0.5 m/s and
the paper circle at 0.2 m/s, from starts up to 0.5 m and 0.5 rad off; the report that produced
them is models/tuning/field-family-tuning.md (its tuned file, field-family-tuned.toml, holds them)."""
