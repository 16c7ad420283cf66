"""What the gateway knows of its vehicle, applied: dead-time prediction and the car-like command mapping.

A thin adapter over :mod:`agvfmu.core.response`. With a measured response (a vehicle file from
``agvfmu identify``) the gateway

* feeds the law the pose the vehicle will have when the setpoint it is about to send starts
  to act (:class:`~agvfmu.core.DelayPredictor`: the measured pose, its transport delay, the
  vehicle's dead time and the setpoints already sent), and samples the reference at that same
  instant, so that the law sees a vehicle without delay;
* asks the vehicle for what makes it deliver the law's command (:func:`~agvfmu.core.response.
  command_for`: the inverse of its speed and yaw-rate delivery, bounded; the speed kept where
  a car-like vehicle needs it to turn).

Without a response nothing is changed: the law sees the measured pose and its command is sent
as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..core import DelayPredictor, ReferenceSample, Response
from ..core.response import ChannelAlignment, command_for
from ..core.trajectory import Reference, tightest_turn
from .frames import Pose
from .vehicle import GatewayError

__all__ = ["Compensator", "LawInput", "check_turns"]


@dataclass(frozen=True)
class LawInput:
    """The pose the law is given and how far past the pose's arrival it stands, s."""

    pose: Pose
    lead: float


def check_turns(reference: Reference, response: Response | None) -> None:
    """Refuse a reference that turns tighter than the vehicle's minimum turning radius.

    Raises
    ------
    GatewayError
        Naming both radii; nothing has been sent to the vehicle.
    """
    radius = response.turn_radius_min if response is not None else 0.0
    tightest = tightest_turn(reference)
    if radius > 0.0 and tightest < radius:
        raise GatewayError(
            f"the trajectory turns on a radius of {tightest:.3g} m, tighter than the vehicle's minimum "
            f"turning radius of {radius:.3g} m (its vehicle file): refused before engaging"
        )


class Compensator:
    """Prediction and command mapping for one run.

    Parameters
    ----------
    response : Response or None
        The vehicle's measured response; None = nothing known (no prediction, no mapping).
    predict : bool
        Feed the law the predicted pose (needs a response). The quicker channel is then held
        back to the slower one's dead time (:class:`~agvfmu.core.response.ChannelAlignment`),
        which makes the prediction exact on the model.
    """

    def __init__(self, response: Response | None, predict: bool) -> None:
        if predict and response is None:
            raise ValueError("prediction needs the vehicle's response (--vehicle FILE)")
        self.response = response
        self.predict = predict
        self._predictor: DelayPredictor | None = None
        self._alignment: ChannelAlignment | None = None
        self._live = response  # the response the prediction runs (the link's delay added at start)

    @property
    def active(self) -> bool:
        """True when something is known of the vehicle (its commands are mapped)."""
        return self.response is not None

    @property
    def pose_delay(self) -> float:
        """s from a pose's measurement to its arrival, as the prediction takes it (the vehicle
        file's, plus what the link adds once started; 0 when nothing is known of the vehicle)."""
        return self._live.pose_delay if self._live is not None else 0.0

    @property
    def lead(self) -> float:
        """s past ``now`` that the predicted pose stands for (0 without prediction)."""
        return self._predictor.lead if self._predictor is not None else 0.0

    def start(self, now: float, v0: float = 0.0, omega0: float = 0.0, link_delay: float = 0.0) -> None:
        """Begin at ``now`` (monotonic s), the vehicle moving at (v0 m/s, omega0 rad/s).

        ``link_delay`` (s, >= 0) is what the link adds, each way, to the delays the vehicle file
        was identified over: the poses arrive that much later and the setpoints act that much
        later, so the prediction runs over the pose delay and both dead times plus it.
        """
        if self.predict and self.response is not None:
            r = self.response
            extra = max(0.0, link_delay)
            self._live = replace(
                r, pose_delay=r.pose_delay + extra, speed_dead_time=r.speed_dead_time + extra,
                yaw_dead_time=r.yaw_dead_time + extra,
            ) if extra > 0.0 else r  # fmt: skip
            self._alignment = ChannelAlignment(self._live, v0, omega0)
            self._predictor = DelayPredictor(self._alignment.response, now, v0, omega0)

    def law_input(self, measured: Pose, arrival: float, now: float) -> LawInput:
        """The pose for the law, from a pose that arrived at ``arrival`` (monotonic s), at ``now``."""
        predictor = self._predictor
        if predictor is None:
            return LawInput(measured, 0.0)
        assert self._live is not None
        measured_at = arrival - self._live.pose_delay
        return LawInput(Pose(*predictor.predict(measured, measured_at, now)), now + predictor.lead - arrival)

    def map(
        self, v: float, omega: float, now: float, reference: ReferenceSample, yaw_rate_max: float
    ) -> tuple[float, float]:
        """What to ask of the vehicle (v m/s, omega rad/s CCW) at ``now`` so it delivers the law's (v, omega).

        ``reference`` is the sample the law was given (its speed and rates: the car-like speed
        floor and the lags' feedforward), ``yaw_rate_max`` the yaw-rate limit (rad/s, 0 = none)
        the mapped yaw rate keeps to. Without a response: unchanged.
        """
        if self.response is None:
            return v, omega
        predictor = self._predictor
        speed = predictor.velocity(now)[0] if predictor is not None else v
        return command_for(
            self.response, v, omega, speed, reference.v, yaw_rate_max,
            dv_ref=reference.dv, domega_ref=reference.domega,
        )  # fmt: skip

    def sent(self, now: float, v: float, omega: float) -> tuple[float, float]:
        """The command (v m/s, omega rad/s) goes to the vehicle at ``now``: the predictor is told exactly
        it, and the channels are aligned (the quicker one held back); returns what to put in the setpoint."""
        predictor, alignment = self._predictor, self._alignment
        if predictor is None or alignment is None:
            return v, omega
        predictor.command(now, v, omega)
        return alignment.send(now, v, omega)

    def stopped(self, now: float) -> None:
        """Zeros went out at ``now`` (on both channels at once): the model is told, the delay line emptied."""
        if self._predictor is not None and self._live is not None:
            self._predictor.command(now, 0.0, 0.0)
            self._alignment = ChannelAlignment(self._live)
