"""The one command pipeline: from the law's output to the setpoint the vehicle is sent.

Each stage does one thing and can be called alone::

    TrackerOutput --body_velocity--> (v, omega) of the tracker's applied wheel speeds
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

from ..core import ReferenceSample, Response, TrackerOutput, Vehicle, body_velocity
from ..core.response import SpeedBias, speed_less_bias
from .ardupilot import Setpoint
from .compensate import Compensator, LawInput
from .control import Limits, limit_command, non_finite
from .frames import Pose, yaw_rate_from_omega

__all__ = ["Command", "CommandPipeline", "Limited", "limit_command"]


@dataclass(frozen=True)
class Limited:
    """The first stages' result: the law's command within the vehicle's limits.

    Attributes
    ----------
    v, omega : float
        m/s and rad/s (CCW): the body velocity of the law's applied wheel speeds, scaled by one
        factor to the limits.
    limited : bool
        A limit scaled it (either one).
    pinned : bool
        The law's own command is beyond a limit (speed or yaw rate), or the tracker's wheel limit
        saturated it: what the pinned-commands fault counts. The mapped command at a limit does
        not count: a car-like vehicle asked for its full steering through a turn (the mapping
        amplifies the yaw rate it under-delivers) is normal, not a diverging loop; a law that
        itself asks more than the vehicle can do for a second is (a limit cycle at the yaw-rate
        limit with the heading swinging +-1.9 rad is caught by nothing else).
    """

    v: float
    omega: float
    limited: bool
    pinned: bool


@dataclass(frozen=True)
class Command:
    """One pass through the pipeline: each stage's (v m/s, omega rad/s CCW) and the setpoint.

    Attributes
    ----------
    law : Limited
        The law's command within the vehicle's limits (and whether it was pinned there).
    mapped : (v, omega)
        What the vehicle is asked to deliver the law's command (the predictor is told this).
    setpoint : Setpoint
        What is sent (the mapped command with its channels aligned; MAVLink's clockwise yaw rate).
    """

    law: Limited
    mapped: tuple[float, float]
    setpoint: Setpoint

    @property
    def limited(self) -> bool:
        return self.law.limited

    @property
    def pinned(self) -> bool:
        return self.law.pinned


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
    speed_bias : bool
        With ``response``: ask the speed less the live bias of the vehicle's reported speed
        against its pose's (:class:`~agvfmu.core.response.SpeedBias`, fed by :meth:`observe`), last,
        after the alignment; the predictor is told the speed the pose is to move at.

    Notes
    -----
    :meth:`limit` (the first two stages) and :meth:`send` (the rest) are apart so the owner can
    check its faults between them: a command the faults forbid never reaches the predictor.
    :meth:`command` is both.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        response: Response | None = None,
        predict: bool = False,
        speed_bias: bool = False,
    ) -> None:
        self.vehicle = vehicle
        self.compensator = Compensator(response, predict)
        self.speed_bias = SpeedBias() if speed_bias and response is not None else None

    def start(self, now: float, link_delay: float = 0.0) -> None:
        """The run engages at ``now`` (s), the vehicle at rest; ``link_delay`` s the link adds each
        way to the vehicle file's delays (see :meth:`.compensate.Compensator.start`)."""
        self.compensator.start(now, link_delay=link_delay)
        if self.speed_bias is not None:
            self.speed_bias.reset()

    def observe(self, t: float, pose: Pose, reported_speed: float) -> None:
        """A measured pose at ``t`` (s, the vehicle's time) and the forward speed reported with it (m/s)."""
        if self.speed_bias is not None:
            self.speed_bias.update(t, pose.x, pose.y, pose.theta, reported_speed)

    def law_input(self, measured: Pose, arrival: float, now: float) -> LawInput:
        """The pose the law is given at ``now`` for a pose that arrived at ``arrival`` (s)."""
        return self.compensator.law_input(measured, arrival, now)

    def limit(self, output: TrackerOutput, limits: Limits) -> Limited:
        """The body velocity of the law's applied wheel speeds within ``limits`` (one factor).

        Raises ValueError when the wheel speeds are not finite.
        """
        if not (math.isfinite(output.omega_left) and math.isfinite(output.omega_right)):
            raise ValueError(f"the tracker's wheel speeds are not finite: {non_finite(output)}")
        v0, omega0 = body_velocity(output.omega_left, output.omega_right, self.vehicle)
        v, omega, scale = limit_command(v0, omega0, limits)
        return Limited(v, omega, scale < 1.0, scale < 1.0 or bool(output.saturated))

    def send(self, now: float, law: Limited, reference: ReferenceSample, limits: Limits) -> Command:
        """The rest, for a command about to go out at ``now``: mapped to what the vehicle delivers,
        within the limits again as one factor, told to the predictor, aligned.

        Raises ValueError when the mapped command is not finite (nothing is told or sent).
        """
        mapped_v, mapped_omega = law.v, law.omega
        if self.compensator.active:
            mapped_v, mapped_omega = self.compensator.map(
                law.v, law.omega, now, reference, limits.yaw_rate_max
            )
            mapped_v, mapped_omega, _ = limit_command(mapped_v, mapped_omega, limits)
        if not (math.isfinite(mapped_v) and math.isfinite(mapped_omega)):
            raise ValueError(f"the mapped command is not finite: v={mapped_v!r}, omega={mapped_omega!r}")
        sent_v, sent_omega = self.compensator.sent(now, mapped_v, mapped_omega)
        if self.speed_bias is not None:
            sent_v = float(speed_less_bias(sent_v, self.speed_bias.bias, limits.speed_max))
        return Command(law, (mapped_v, mapped_omega), Setpoint(sent_v, yaw_rate_from_omega(sent_omega)))

    def command(
        self, now: float, output: TrackerOutput, reference: ReferenceSample, limits: Limits
    ) -> Command:
        """All the stages: the setpoint to send at ``now`` for the law's ``output`` on ``reference``.

        Raises ValueError when a number of the law's output or of a stage is not finite.
        """
        return self.send(now, self.limit(output, limits), reference, limits)

    def stopped(self, now: float) -> None:
        """Zeros went out at ``now``: the predictor is told, the alignment's delay line emptied."""
        self.compensator.stopped(now)
