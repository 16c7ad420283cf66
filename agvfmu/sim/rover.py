"""The channel-response plant and the tracker-side delay prediction of the in-process loop.

:class:`RoverPlant` is the plant of a scenario that carries a vehicle response (its
``[response]`` section or an included vehicle file): the tracker's wheel speeds, clipped to the
plant's motor limit, become the body setpoint of their :func:`~agvfmu.core.kinematics.body_velocity`,
which a :class:`~agvfmu.core.response.RoverModel` answers channel by channel; the pose it
reports at t is the model's pose ``pose_delay`` earlier (plus the plant's measurement noise,
drawn as :class:`~agvfmu.core.plant.DiffDrivePlant` draws it).

:class:`TrackerPrediction` is the tracker's side of delay-aware tracking: a
:class:`~agvfmu.core.response.DelayPredictor` fed with the commands the tracker applied (the
body velocity of its saturated wheel speeds), which turns the measured pose at t into the
predicted pose at t + lead; the tracker is then handed the reference at t + lead.

As the gateway does (:class:`agvfmu.mavlink.compensate.Compensator`), in the same order, the
tracker that predicts also knows the vehicle's delivery: its command is first mapped to what
makes the vehicle deliver it (:func:`~agvfmu.core.response.command_for`: the inverse of the
speed and yaw-rate gains and of the car-like low-speed fall-off, at the speed the predictor
gives for the instant the command acts; the speed kept where a car-like vehicle needs it to
turn, up to the reference's speed); the predictor is fed that mapped command, and the
quicker channel is then held back to the slower channel's dead time
(:class:`~agvfmu.core.response.ChannelAlignment`): its model is the aligned response (both
channels with the slower dead time, so its lead is that dead time and the prediction is exact
on the model), and the plant is sent what comes out of it. The loop ``agvfmu tune --vehicle``
tunes is then the gateway's.

Two differences from the gateway, both of limits: the gateway bounds the mapped yaw rate by
the vehicle's turn-rate limit (``yaw_rate_max``, from the vehicle's parameters); a simulator
has no such parameter, so its default is 0 (none). The gateway clips the mapped speed to its
speed limit after the predictor has been fed; here the plant clips the wheel speeds it is sent
to ``wheel_speed_max``, equally after (the predictor is not told of either clip). The
gateway's ``--vehicle FILE --no-predict`` (the mapping without prediction, the law's own speed
standing for the vehicle's) has no simulator twin: a simulated tracker maps only when it
predicts.
"""

from __future__ import annotations

import random

from ..core import PlantOptions, ReferenceSample, Response, Vehicle
from ..core.kinematics import body_velocity, wheel_speeds
from ..core.plant import pose_noise
from ..core.response import ChannelAlignment, DelayPredictor, RoverModel, command_for

__all__ = ["RoverPlant", "TrackerPrediction"]


class RoverPlant:
    """A vehicle answering (speed, yaw rate) setpoints with a :class:`~agvfmu.core.response.Response`.

    The calling convention of :class:`~agvfmu.core.plant.DiffDrivePlant` (``step(t, h, left,
    right)``, ``measured_pose``, ``velocity``), so the in-process loop drives either.

    Parameters
    ----------
    x0, y0, theta0 : float
        Initial pose, m, m, rad.
    vehicle : Vehicle
        The plant's wheel radius and track width (wheel speeds -> body velocity).
    options : PlantOptions
        The plant's options: of them ``wheel_speed_max`` (each wheel clipped to it), ``v0``,
        ``omega0`` and the noise act; dead time, lag and acceleration limit are the response's.
    response : Response
    """

    def __init__(
        self, x0: float, y0: float, theta0: float, vehicle: Vehicle, options: PlantOptions, response: Response
    ) -> None:
        self.vehicle = vehicle
        self.options = options
        self.response = response
        keep = response.pose_delay + 1.0 if response.pose_delay > 0.0 else 0.0
        self.model = RoverModel(x0, y0, theta0, response, options.v0, options.omega0, 0.0, record=keep)
        self._rng = random.Random(int(options.noise_seed))
        self._noise = (0.0, 0.0, 0.0)
        self._sample_noise()

    def _sample_noise(self) -> None:
        self._noise = pose_noise(self._rng, self.options)  # drawn as DiffDrivePlant draws it

    @property
    def true_pose(self) -> tuple[float, float, float]:
        """The pose now, m, m, rad."""
        return self.model.pose

    @property
    def measured_pose(self) -> tuple[float, float, float]:
        """The pose as it arrives now: the pose ``pose_delay`` ago plus this instant's noise (and the
        response's ``heading_offset`` on its heading)."""
        model = self.model
        delay = self.response.pose_delay
        x, y, theta = model.pose_at(model.t - delay) if delay > 0.0 else model.pose
        nx, ny, nth = self._noise
        return x + nx, y + ny, theta + nth + self.response.heading_offset

    @property
    def velocity(self) -> tuple[float, float]:
        """Speed (m/s) and yaw rate delivered (rad/s) now."""
        return self.model.velocity

    def step(self, t: float, h: float, omega_left: float, omega_right: float) -> None:
        """Give the wheel speeds (rad/s) at t as a body setpoint and advance to t + h."""
        limit = self.options.wheel_speed_max
        if limit > 0.0:
            omega_left = min(max(omega_left, -limit), limit)
            omega_right = min(max(omega_right, -limit), limit)
        v, omega = body_velocity(omega_left, omega_right, self.vehicle)
        self.model.step(t, h, v, omega)
        self._sample_noise()


class TrackerPrediction:
    """The tracker's dead-time compensation: measured pose at t -> predicted pose at t + lead.

    Parameters
    ----------
    response : Response
        The tracker's model of the vehicle (its pose delay included): the predictor's, and the
        delivery its commands are mapped through.
    vehicle : Vehicle
        The tracker's geometry: its wheel speeds -> the body setpoint, and the body setpoint
        sent -> the wheel speeds sent.
    v0, omega0 : float
        The vehicle's speed (m/s) and yaw rate (rad/s) at t0; also what the alignment sends
        for a held channel until the first command is old enough.
    t0 : float
        Time of the first command, s.
    yaw_rate_max : float
        Bound on the mapped yaw rate, rad/s (0: the response's own ``yaw_rate_max``, the
        vehicle's cap, as the gateway bounds it by the vehicle's ATC_STR_RAT_MAX).

    Attributes
    ----------
    alignment : ChannelAlignment
        The delay line holding the quicker channel back (``holds``: s per channel).
    predictor : DelayPredictor
        Over ``alignment.response``.
    lead : float
        s past t that the predicted pose stands for: the slower dead time.
    mapped : bool
        True when the mapping changes commands (gains other than 1, or a car-like vehicle).
    """

    def __init__(
        self,
        response: Response,
        vehicle: Vehicle,
        v0: float = 0.0,
        omega0: float = 0.0,
        t0: float = 0.0,
        yaw_rate_max: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.response = response
        self.yaw_rate_max = yaw_rate_max if yaw_rate_max > 0.0 else response.yaw_rate_max
        self.alignment = ChannelAlignment(response, v0, omega0)
        self.predictor = DelayPredictor(self.alignment.response, t0, v0, omega0)
        self.lead = self.predictor.lead
        self.pose_delay = response.pose_delay
        self.aligned = any(hold > 0.0 for hold in self.alignment.holds)
        self.mapped = (
            response.car_like or response.speed_gain != 1.0 or response.yaw_gain != 1.0
            or response.speed_lag > 0.0 or response.yaw_lag > 0.0
        )  # fmt: skip

    def predict(self, measured: tuple[float, float, float], t: float) -> tuple[float, float, float]:
        """The pose at t + lead from the pose that arrived at t (measured at t - pose_delay)."""
        return self.predictor.predict(measured, t - self.pose_delay, t)

    def applied(
        self, t: float, omega_left: float, omega_right: float, reference: ReferenceSample
    ) -> tuple[float, float]:
        """The wheel speeds (rad/s) the tracker applied at t in; the wheel speeds to send at t out.

        Their body setpoint is mapped through the vehicle's delivery
        (:func:`~agvfmu.core.response.command_for`, at the predictor's speed for t + lead and
        the reference's speed and rates: the lags' feedforward), the predictor gets the mapped setpoint, and
        what is sent is the alignment's output for it, as wheel speeds of the tracker's
        geometry (the input itself when the mapping changes nothing and both channels have
        the same dead time).
        """
        if not (self.mapped or self.aligned):
            self.predictor.command(t, *body_velocity(omega_left, omega_right, self.vehicle))
            return omega_left, omega_right
        v, omega = body_velocity(omega_left, omega_right, self.vehicle)
        if self.mapped:
            speed = self.predictor.velocity(t)[0]
            v, omega = command_for(
                self.response, v, omega, speed, reference.v, self.yaw_rate_max,
                dv_ref=reference.dv, domega_ref=reference.domega,
            )  # fmt: skip
        self.predictor.command(t, v, omega)
        if self.aligned:
            v, omega = self.alignment.send(t, v, omega)
        return wheel_speeds(v, omega, self.vehicle)
