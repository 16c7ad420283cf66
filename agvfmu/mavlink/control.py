"""The law as the gateway evaluates it: in-process (agvfmu.core) or through AGVTracker.fmu.

Both take a reference sample and a pose in the tracker's frame and return the core's
:class:`~agvfmu.core.TrackerOutput`; neither re-implements anything. :func:`body_setpoint`
turns that output into the (v, omega) the vehicle is asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from ..core import ReferenceSample, TrackerOutput, Vehicle, body_velocity, track
from ..core.kinematics import select_scalar
from ..core.response import limit_factor
from ..fmi.instance import FMICallException, FMUInstance
from ..fmi.interface import TRACKER
from ..sim.scenarios import Scenario
from .frames import Pose

__all__ = ["Law", "InProcessLaw", "FMULaw", "Limits", "body_setpoint", "limit_command", "non_finite"]

_REAL_OUTPUTS = TRACKER.names("output", "Real")  # TrackerOutput's fields but saturated
_BOOLEAN_OUTPUTS = TRACKER.names("output", "Boolean")


class Law(Protocol):
    """One tracker evaluation: reference and pose in, the core's tracker output out."""

    def __call__(self, reference: ReferenceSample, pose: Pose) -> TrackerOutput: ...

    def close(self) -> None: ...


class InProcessLaw:
    """:func:`agvfmu.core.track` with the scenario's gains and tracker geometry."""

    def __init__(self, scenario: Scenario) -> None:
        self.gains = scenario.gains()
        self.vehicle = scenario.tracker_vehicle()

    def __call__(self, reference: ReferenceSample, pose: Pose) -> TrackerOutput:
        return track(reference, pose.x, pose.y, pose.theta, self.gains, self.vehicle)

    def close(self) -> None:
        pass


class FMULaw:
    """AGVTracker.fmu through fmpy: its 10 inputs set by name, its outputs read by name.

    The instance is set up with the scenario's tracker parameters. Each evaluation sets the
    inputs and reads the outputs at the same communication point (the tracker has direct
    feedthrough and no state, so it is never stepped).
    """

    def __init__(self, path: Path, scenario: Scenario) -> None:
        self.vehicle = scenario.tracker_vehicle()
        self.instance = FMUInstance(Path(path))
        try:
            self.instance.setup(dict(scenario.tracker))
            self._inputs = self.instance.refs(TRACKER.inputs)
            self._outputs = self.instance.refs(_REAL_OUTPUTS)
            self._saturated = self.instance.refs(_BOOLEAN_OUTPUTS)
        except BaseException:
            self.instance.close()
            raise
        fmu = self.instance.fmu
        self._set, self._get, self._get_bool = fmu.setReal, fmu.getReal, fmu.getBoolean

    def __call__(self, reference: ReferenceSample, pose: Pose) -> TrackerOutput:
        try:
            self._set(self._inputs, [*reference, pose.x, pose.y, pose.theta])
            left, right, v_cmd, omega_cmd, x_e, y_e, theta_e = self._get(self._outputs)
            saturated = bool(self._get_bool(self._saturated)[0])
        except FMICallException as error:  # one error type, and fmi2Fatal remembered
            raise self.instance.failed("evaluating the tracker", error) from None
        return TrackerOutput(left, right, v_cmd, omega_cmd, x_e, y_e, theta_e, saturated)

    def close(self) -> None:
        self.instance.close()


@dataclass(frozen=True)
class Limits:
    """The vehicle's limits on what it is asked for: speed m/s and yaw rate rad/s (0 = none)."""

    speed_max: float = 0.0
    yaw_rate_max: float = 0.0

    def __post_init__(self) -> None:
        for name in ("speed_max", "yaw_rate_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Limits.{name} must be >= 0 (0 = no limit), got {value!r}")


def non_finite(output: TrackerOutput) -> str | None:
    """``"NAME=VALUE"`` of the first of the tracker output's numbers that is not finite, or None."""
    for name, value in zip(TrackerOutput._fields, output, strict=True):
        if name != "saturated" and not math.isfinite(value):
            return f"{name}={value!r}"
    return None


def body_setpoint(output: TrackerOutput, vehicle: Vehicle, limits: Limits) -> tuple[float, float, bool]:
    """Forward speed v (m/s) and yaw rate omega (rad/s, CCW) to ask of the vehicle.

    The body velocity of the tracker's applied wheel speeds (so its wheel-speed limit acts),
    then scaled by one factor so that neither of the vehicle's limits is exceeded: the
    commanded curvature is kept, as the core's wheel-speed limit keeps it.

    Returns
    -------
    (v, omega, limited)
        ``limited`` is true when the vehicle's limits scaled the command.

    Raises
    ------
    ValueError
        The wheel speeds are not finite (a limit compares false on NaN, and inf * 0 is NaN:
        nothing non-finite is ever scaled into a setpoint).
    """
    if not (math.isfinite(output.omega_left) and math.isfinite(output.omega_right)):
        raise ValueError(f"the tracker's wheel speeds are not finite: {non_finite(output)}")
    v, omega = body_velocity(output.omega_left, output.omega_right, vehicle)
    v, omega, scale = limit_command(v, omega, limits)
    return v, omega, scale < 1.0


def limit_command(v: float, omega: float, limits: Limits) -> tuple[float, float, float]:
    """(v, omega) scaled by one factor in (0, 1] so neither limit is exceeded; returns (v, omega, factor).

    A limit of 0 is none. One factor on both keeps the curvature omega / v of the command: the
    core's :func:`~agvfmu.core.response.limit_factor`, on floats.
    """
    scale = limit_factor(v, omega, limits.speed_max, limits.yaw_rate_max, abs, min, select_scalar)
    return v * scale, omega * scale, scale
