"""The one command pipeline: from the law's output to the setpoint the vehicle is sent.

Each stage does one thing and can be called alone::

    TrackerOutput --body_setpoint--> (v, omega) of the tracker's applied wheel speeds
                  --limit_command--> the vehicle's limits as one factor on both (the curvature kept)
                  --Compensator.map--> what the vehicle must be asked to deliver that (a vehicle file)
                  --limit_command--> within the limits again, as one factor (the mapping may ask more)
                  --Compensator.sent--> the predictor told exactly this command; the channels aligned
                  --> Setpoint (forward speed, MAVLink yaw rate)

Nothing after the predictor changes the command, so the predictor always believes what was sent.
Without a vehicle file the mapping, the prediction and the alignment pass the command through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..core import ReferenceSample, Response, TrackerOutput, Vehicle
from .ardupilot import Setpoint
from .compensate import Compensator, LawInput
from .control import Limits, body_setpoint, limit_command
from .frames import Pose, yaw_rate_from_omega

__all__ = ["Command", "CommandPipeline", "limit_command"]


@dataclass(frozen=True)
class Command:
    """One pass through the pipeline: each stage's (v m/s, omega rad/s CCW) and the setpoint.

    Attributes
    ----------
    law : (v, omega)
        The body velocity of the tracker's applied wheel speeds, within the vehicle's limits.
    limited : bool
        The vehicle's limits scaled the law's command (or the tracker's wheel limit saturated it).
    mapped : (v, omega)
        What the vehicle is asked to deliver the law's command (the predictor is told this).
    setpoint : Setpoint
        What is sent (the mapped command with its channels aligned; MAVLink's clockwise yaw rate).
    """

    law: tuple[float, float]
    limited: bool
    mapped: tuple[float, float]
    setpoint: Setpoint


class CommandPipeline:
    """The stages of one run, with the vehicle's geometry (the tracker's) and what is known of it.

    Parameters
    ----------
    vehicle : Vehicle
        The tracker's wheel geometry (its wheel speeds are turned back into v, omega with it).
    response : Response or None
        The vehicle's measured response (a vehicle file); None: nothing known.
    predict : bool
        Feed the law the pose predicted to when the setpoint acts (needs ``response``).
    """

    def __init__(self, vehicle: Vehicle, response: Response | None = None, predict: bool = False) -> None:
        self.vehicle = vehicle
        self.compensator = Compensator(response, predict)

    def start(self, now: float) -> None:
        """The run engages at ``now`` (s), the vehicle at rest."""
        self.compensator.start(now)

    def law_input(self, measured: Pose, arrival: float, now: float) -> LawInput:
        """The pose the law is given at ``now`` for a pose that arrived at ``arrival`` (s)."""
        return self.compensator.law_input(measured, arrival, now)

    def command(
        self, now: float, output: TrackerOutput, reference: ReferenceSample, limits: Limits
    ) -> Command:
        """The setpoint to send at ``now`` for the law's ``output`` on ``reference``, within ``limits``.

        Raises
        ------
        ValueError
            A number of the law's output or of a stage is not finite (nothing is sent).
        """
        v, omega, limited = body_setpoint(output, self.vehicle, limits)
        limited = limited or bool(output.saturated)
        mapped_v, mapped_omega = v, omega
        if self.compensator.active:
            mapped_v, mapped_omega = self.compensator.map(v, omega, now, reference, limits.yaw_rate_max)
            mapped_v, mapped_omega, _ = limit_command(mapped_v, mapped_omega, limits)
        if not (math.isfinite(mapped_v) and math.isfinite(mapped_omega)):
            raise ValueError(f"the mapped command is not finite: v={mapped_v!r}, omega={mapped_omega!r}")
        sent_v, sent_omega = self.compensator.sent(now, mapped_v, mapped_omega)
        return Command(
            (v, omega), limited, (mapped_v, mapped_omega), Setpoint(sent_v, yaw_rate_from_omega(sent_omega))
        )

    def stopped(self, now: float) -> None:
        """Zeros went out at ``now``: the predictor is told, the alignment's delay line emptied."""
        self.compensator.stopped(now)
