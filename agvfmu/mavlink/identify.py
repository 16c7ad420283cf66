"""``agvfmu identify``'s excitation: drive a vehicle through steps of speed and yaw rate, and record it.

:class:`Identifier` works through a :class:`~.session.VehicleSession`, as the gateway does: the
same refusal of anything that is not an ArduPilot Rover, the same limits (its ``speed`` and
``yaw_rate``, within the vehicle's WP_SPEED and ATC_STR_RAT_MAX), the same pose checks (finite,
no jump, in stamp order, fresh by arrival and by the vehicle's clock) and the same exit. It asks
for the pose streams at the highest rate granted (50 Hz down the ladder: 40 Hz on ArduPilot),
measures the offset of the vehicle's clock with TIMESYNC (the exchange with the shortest round
trip), puts the vehicle in GUIDED and arms it when asked, and then drives :func:`excitation`,
recording every setpoint at its send time and every pose with its
arrival, its ``time_boot_ms``, position, heading, speed and yaw rate (a
:class:`~agvfmu.sim.identification.Recording` for :func:`~agvfmu.sim.identification.identify_response`).

The excitation (:func:`probe_segments`, then :func:`main_segments`): a yaw-rate step in place
(the probe: a vehicle whose yaw rate stays near zero steers like a car), its reversal, steps
and a reversal of speed (forward, then as far back), and yaw steps while driving at half and
full speed, forward and then retraced in reverse, so the run ends near where it started. It
stays within ``speed`` and ``yaw_rate``; :func:`excitation_extent` checks up front that it
fits the square of side ``space`` around the start, and every pose is checked against that
square while driving (leaving it stops the run).

On any exit (the end, an abort, a signal, an error) the vehicle gets zero setpoints if it was
driven and, if the identifier itself switched it to GUIDED or armed it, is put in HOLD (a
person's mode change is never overruled).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

from ..core import Response, RoverModel
from ..core.response import relative_pose
from ..errors import AgvfmuError
from ..sim.identification import PoseSample, Recording, SetpointSample
from .ardupilot import GUIDED, Setpoint, mode_name
from .frames import yaw_rate_from_omega
from .link import Link, mavlink
from .pose import StampedPose
from .session import SessionConfig, VehicleSession
from .vehicle import GatewayError, OnExit, VehicleTracker

__all__ = [
    "IdentifyConfig",
    "IdentifyError",
    "Identifier",
    "Segment",
    "probe_segments",
    "main_segments",
    "excitation",
    "excitation_extent",
    "check_space",
    "SPACE_MARGIN",
]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

SPACE_MARGIN = 0.75
"""Share of the square's half side the planned excitation may use (the rest: dead time, braking)."""

_STOP_SETPOINTS = 3  # zero setpoints sent on exit, _STOP_PERIOD apart
_STOP_PERIOD = 0.05  # s
_PROBE_TAIL = 0.4  # s: the probe's last poses that decide whether the vehicle turned
_TURNED = 0.25  # share of the asked yaw rate a vehicle that turns in place shows at least


class IdentifyError(AgvfmuError, RuntimeError):
    """The excitation could not run or was stopped (the reason is the message)."""


@dataclass(frozen=True)
class Segment:
    """One piece of the excitation: hold (v m/s, omega rad/s CCW) for ``duration`` s."""

    duration: float
    v: float
    omega: float


@dataclass(frozen=True)
class IdentifyConfig:
    """How the excitation runs; m/s, rad/s, m, s, Hz.

    Attributes
    ----------
    speed, yaw_rate : float
        The largest forward speed and yaw rate asked (the speed also capped at WP_SPEED).
    space : float
        Side of the square around the start the vehicle must stay in.
    arm : bool
        Put the vehicle in GUIDED and arm it (else wait for a person to).
    allow_boat : bool
        Also drive an ArduPilot Rover that says it is a boat.
    pose_rate : float
        Pose rate asked first (lower ones are tried when the vehicle denies it).
    setpoint_rate : float
        Rate the current setpoint is repeated at (each step is also sent at its instant).
    connect_timeout, arm_timeout : float
        Give up when no vehicle is heard, or it is not GUIDED and armed, within this.
    pose_stale, heartbeat_timeout : float
        Stop driving when the pose, or the vehicle's heartbeat, is older than this.
    timesync_count : int
        TIMESYNC answers to collect (the shortest round trip is used).
    target_system : int
        The vehicle's system id (0: the first autopilot heard).
    system_id, component_id : int
        Our own MAVLink ids.
    """

    speed: float = 0.5
    yaw_rate: float = 1.0
    space: float = 4.0
    arm: bool = False
    allow_boat: bool = False
    pose_rate: float = 50.0
    setpoint_rate: float = 20.0
    connect_timeout: float = 10.0
    arm_timeout: float = 90.0
    pose_stale: float = 0.5
    heartbeat_timeout: float = 2.0
    timesync_count: int = 10
    target_system: int = 0
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        for name in ("speed", "yaw_rate", "space", "pose_rate", "setpoint_rate", "connect_timeout",
                     "arm_timeout", "pose_stale", "heartbeat_timeout"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if self.timesync_count < 1:
            raise ValueError(f"timesync_count must be >= 1, got {self.timesync_count!r}")
        self.session()

    def session(self) -> SessionConfig:
        """The vehicle session's part: the excitation's speed and yaw rate are its limits (the
        yaw rate the car's turning-radius probe may ask, :data:`TURN_PROBE` times it)."""
        return SessionConfig(
            arm=self.arm, allow_boat=self.allow_boat, speed_max=self.speed,
            yaw_rate_max=TURN_PROBE * self.yaw_rate,
            pose_rate=self.pose_rate, pose_stale=self.pose_stale, heartbeat_timeout=self.heartbeat_timeout,
            connect_timeout=self.connect_timeout, arm_timeout=self.arm_timeout,
            target_system=self.target_system,
            system_id=self.system_id, component_id=self.component_id,
        )  # fmt: skip


# -- the excitation ------------------------------------------------------------------------


TURN_PROBE = 2.0
"""The car's turning-radius probe asks at most this times the excitation's yaw rate (a car at the
excitation's speed delivers about speed / yaw_full_speed of the rate asked: at 0.5 m/s and 1 rad/s
asked, a 1 m radius, wider than many cars' tightest; twice that reaches it)."""


def _cap(value: float | None) -> float:
    """A vehicle's limit parameter as a vehicle file's cap: the value when finite and > 0, else 0 (none)."""
    return value if value is not None and math.isfinite(value) and value > 0.0 else 0.0


def probe_segments(speed: float, yaw_rate: float) -> tuple[Segment, ...]:
    """At rest, then a yaw-rate step in place: whether the vehicle turns says how it steers."""
    return Segment(0.5, 0.0, 0.0), Segment(1.0, 0.0, yaw_rate)


def main_segments(
    speed: float, yaw_rate: float, car_like: bool, turn_probe: float = 0.0
) -> tuple[Segment, ...]:
    """The excitation after the probe (a car-like vehicle is not turned in place again).

    The yaw step's reversal in place; speed steps forward, back twice as long, forward again
    and a stop (the reversals' delays cancel, so it ends where it began); yaw steps and
    reversals at half and at full speed, for a car-like vehicle after ``turn_probe`` rad/s
    (more than it can turn at ``speed``: its vehicle's ATC_STR_RAT_MAX, up to twice
    ``yaw_rate``) held 1.5 s at full speed, so that its tightest turn shows (identify's fit finds
    the turning radius there); a stop, the same path in reverse (every speed and yaw rate
    negated, in reverse order) and a stop.
    """
    v, w = speed, yaw_rate
    in_place = ((Segment(1.0, 0.0, -w),) if not car_like else ()) + (Segment(0.8, 0.0, 0.0),)
    steps = (Segment(1.2, v, 0.0), Segment(2.4, -v, 0.0), Segment(1.2, v, 0.0), Segment(0.8, 0.0, 0.0))
    forward: tuple[Segment, ...] = (
        Segment(0.5, 0.5 * v, 0.0), Segment(0.7, 0.5 * v, w), Segment(0.7, 0.5 * v, -w),
        Segment(0.4, v, 0.0), Segment(0.6, v, w), Segment(0.6, v, -w),
    )  # fmt: skip
    if car_like and turn_probe > 0.0:  # first: it keeps the path nearest the start
        forward = (Segment(1.5, v, turn_probe), *forward)
    back = tuple(Segment(s.duration, -s.v, -s.omega) for s in reversed(forward))
    return (*in_place, *steps, *forward, Segment(0.8, 0.0, 0.0), *back, Segment(1.0, 0.0, 0.0))


def excitation(
    speed: float, yaw_rate: float, car_like: bool, turn_probe: float | None = None
) -> tuple[Segment, ...]:
    """The whole excitation: :func:`probe_segments` then :func:`main_segments` (``turn_probe``
    by default the most it may be, twice ``yaw_rate``)."""
    probe = TURN_PROBE * yaw_rate if turn_probe is None else turn_probe
    return probe_segments(speed, yaw_rate) + main_segments(speed, yaw_rate, car_like, probe)


def excitation_extent(segments: Sequence[Segment], step: float = 0.02) -> float:
    """Largest offset (m) from the start, along its heading or across it, on the ideal vehicle.

    The ideal vehicle (no dead time, lag or limit) drives the segments' path at their speeds.
    """
    model = RoverModel(0.0, 0.0, 0.0, Response())
    t, extent = 0.0, 0.0
    for segment in segments:
        model.command(t, segment.v, segment.omega)
        n = max(1, math.ceil(segment.duration / step))
        for i in range(1, n + 1):
            model.advance(t + segment.duration * i / n)
            extent = max(extent, abs(model.x), abs(model.y))
        t += segment.duration
    return extent


def check_space(config: IdentifyConfig, speed: float) -> None:
    """Refuse (IdentifyError) an excitation at ``speed`` m/s that does not fit ``config.space``."""
    need = max(excitation_extent(excitation(speed, config.yaw_rate, c)) for c in (False, True))
    if need > SPACE_MARGIN * 0.5 * config.space:
        raise IdentifyError(
            f"--space {config.space:g} m is too small for --speed {speed:g} m/s: the excitation drives "
            f"{need:.2f} m from the start, which needs a square of at least "
            f"{2.0 * need / SPACE_MARGIN:.1f} m (lower --speed or give more --space)"
        )


# -- the driver -----------------------------------------------------------------------------


class Identifier:
    """Run the excitation on a vehicle over ``link`` and record it.

    Parameters
    ----------
    link : Link
        Open MAVLink link to the vehicle (owned by the caller).
    config : IdentifyConfig

    Attributes
    ----------
    speed, yaw_rate : float
        The excitation's top speed (m/s) and yaw rate (rad/s): the config's, capped at the
        vehicle's WP_SPEED and ATC_STR_RAT_MAX once they are read.
    pose_rate : float or None
        The pose rate the vehicle accepted, Hz.
    """

    def __init__(self, link: Link, config: IdentifyConfig | None = None) -> None:
        self.link = link
        self.config = config or IdentifyConfig()
        c = self.config
        check_space(c, c.speed)
        self.session = VehicleSession(link, c.session(), on_pose=self._record_pose)
        self.clock = link.clock
        self.speed = c.speed
        self.yaw_rate = c.yaw_rate
        self.turn_probe = TURN_PROBE * c.yaw_rate
        self.pose_rate: float | None = None
        self.setpoints: list[SetpointSample] = []
        self.pose_samples: list[PoseSample] = []
        self.car_like = False
        self._stop_reason: str | None = None
        self._driven = False
        self._person = False  # a person (or a failsafe) changed the mode or disarmed while driving

    @property
    def vehicle(self) -> VehicleTracker:
        """The session's vehicle tracker (identity, mode, armed, texts, parameters)."""
        return self.session.vehicle

    # -- public -------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        """Ask the run to stop (a signal handler may call this): zero setpoints, HOLD, IdentifyError."""
        self._stop_reason = reason

    def run(self) -> Recording:
        """Prepare the vehicle, drive the excitation, and return what was recorded.

        Raises
        ------
        IdentifyError
            The run was stopped: the pose left the square, went stale, jumped or was not finite,
            the vehicle left GUIDED, its heartbeat was lost, or :meth:`request_stop`.
        GatewayError
            No vehicle, a vehicle that is not a rover or whose limits are unknown, or it did not
            enter GUIDED and arm in time.
        """
        self.session.start()
        try:
            self._prepare()
            self._drive()
        finally:
            self._finish()
        vehicle = self.vehicle  # its own caps (WP_SPEED, ATC_STR_RAT_MAX), for the vehicle file
        return Recording(
            self.setpoints,
            self.pose_samples,
            *self.clock_offset(),
            car_like=self.car_like,
            space=self.config.space,
            speed_max=_cap(vehicle.wp_speed),
            yaw_rate_max=math.radians(_cap(vehicle.turn_rate_max)),
        )

    def clock_offset(self) -> tuple[float | None, float]:
        """(local s of the vehicle's time 0, half the round trip s) from the best TIMESYNC."""
        return self.session.timesync.offset()

    # -- the phases -------------------------------------------------------------------------

    def _prepare(self) -> None:
        c, session = self.config, self.session
        while True:
            now = self.clock.monotonic()
            self._service(now)
            if self._stop_reason is not None:
                raise IdentifyError(f"stopped before driving: {self._stop_reason}")
            if session.fault is not None:
                raise IdentifyError(f"stopped before driving: {session.fault}")
            if self._ready(now):
                break
            if not c.arm and self.vehicle.system is not None and now - session.started > c.arm_timeout:
                raise IdentifyError(
                    f"the vehicle was not put in GUIDED and armed within {c.arm_timeout:g} s (--arm does it)"
                )
            self._receive(now + 0.02)
        limits = session.limits
        assert limits is not None  # _ready: known
        if limits.speed_max < self.speed:
            log.info("speed %.3g m/s capped at the vehicle's WP_SPEED %.3g m/s", self.speed, limits.speed_max)
            self.speed = limits.speed_max
        if limits.yaw_rate_max < self.yaw_rate:
            log.info(
                "yaw rate %.3g rad/s capped at the vehicle's ATC_STR_RAT_MAX %.3g deg/s",
                self.yaw_rate, math.degrees(limits.yaw_rate_max),
            )  # fmt: skip
            self.yaw_rate = limits.yaw_rate_max
        self.turn_probe = limits.yaw_rate_max  # ATC_STR_RAT_MAX, at most TURN_PROBE * yaw_rate
        if not session.timesync.samples:
            log.warning("the vehicle answered no TIMESYNC: the pose delay cannot be measured")

    def _ready(self, now: float) -> bool:
        session = self.session
        if session.motion_cause(now) is not None or not session.timesync.settled:
            return False
        self.pose_rate = session.pose_rate(now)
        wanted = 0.8 * (self.pose_rate or 1.0)
        return session.poses.rate(now) >= wanted

    def _drive(self) -> None:
        latest = self.session.poses.latest
        assert latest is not None  # _ready saw a fresh pose
        origin = (latest.pose.x, latest.pose.y, latest.pose.theta)
        v, w = self.speed, self.yaw_rate
        plan = list(probe_segments(v, w))
        probed = len(plan)
        log.info("driving the excitation (%.3g m/s, %.3g rad/s, %.3g m square)", v, w, self.config.space)
        period = 1.0 / self.config.setpoint_rate
        begin = self.clock.monotonic()
        k = 0
        while k < len(plan):
            segment = plan[k]
            end = begin + segment.duration
            self._check(begin, origin)
            self._send(segment.v, segment.omega)
            self._driven = True
            repeats = 1
            while True:
                now = self.clock.monotonic()
                if now >= end:
                    break
                self._service(now)
                self._check(now, origin)
                due = begin + repeats * period
                if now >= due:
                    self._send(segment.v, segment.omega)
                    repeats += 1
                    due = begin + repeats * period
                self._receive(min(end, due))
            begin = end  # counted from the plan, never from when the loop woke
            k += 1
            if k == probed:
                self.car_like = self._probe_says_car_like(end, w)
                if self.car_like:
                    log.info(
                        "no yaw rate from the in-place turn: a car-like vehicle, yaw steps while driving"
                    )
                plan += main_segments(v, w, self.car_like, self.turn_probe)
        log.info(
            "excitation done in %.1f s",
            self.clock.monotonic() - (self.setpoints[0].time if self.setpoints else 0.0),
        )

    def _probe_says_car_like(self, end: float, yaw_rate: float) -> bool:
        tail = [p.omega for p in self.pose_samples if p.arrival >= end - _PROBE_TAIL]
        if not tail:
            return False
        return sum(abs(w) for w in tail) / len(tail) < _TURNED * abs(yaw_rate)

    def _check(self, now: float, origin: tuple[float, float, float]) -> None:
        """Why driving must stop now (raises IdentifyError): the session's policy, then the square."""
        c, session, v = self.config, self.session, self.vehicle
        if self._stop_reason is not None:
            raise IdentifyError(f"stopped: {self._stop_reason}")
        cause = session.motion_cause(now)
        if cause is not None:
            if session.fault is None and (v.mode != GUIDED or not v.armed):
                self._person = True
                state = "disarmed" if not v.armed else f"switched to {mode_name(v.mode)}"
                raise IdentifyError(f"stopped: the vehicle was {state} during the excitation")
            raise IdentifyError(f"stopped: {cause}")
        latest = session.poses.latest
        assert latest is not None
        ahead, left, _ = relative_pose(origin, (latest.pose.x, latest.pose.y, latest.pose.theta))
        half = 0.5 * c.space
        if abs(ahead) > half or abs(left) > half:
            raise IdentifyError(
                f"stopped: the vehicle left the {c.space:g} m square around the start "
                f"({ahead:+.2f} m ahead, {left:+.2f} m left of it)"
            )

    def _finish(self) -> None:
        """Zero setpoints if it was driven; HOLD if we switched it to GUIDED or armed it."""
        try:
            if self._driven:
                self.session.stop(_STOP_SETPOINTS, _STOP_PERIOD, on_send=self._record_zero)
            if not self._person:
                self.session.leave(OnExit.HOLD)
        except OSError as error:  # the link itself may be what failed
            log.error("could not stop the vehicle: %s", error)

    # -- periodic work and receiving ---------------------------------------------------------

    def _service(self, now: float) -> None:
        self.session.service(now, prepare=not self._driven)

    def _receive(self, deadline: float) -> None:
        try:
            self.session.pump(deadline)
        except GatewayError as error:
            if self._driven:
                raise IdentifyError(f"stopped: {error}") from None
            raise

    def _record_pose(self, latest: StampedPose) -> None:
        pose = latest.pose
        self.pose_samples.append(
            PoseSample(latest.arrival, latest.stamp_ms, pose.x, pose.y, pose.theta, latest.v, latest.omega)
        )

    def _record_zero(self) -> None:
        """A zero setpoint of the stop, recorded as every setpoint is."""
        self.setpoints.append(SetpointSample(self.clock.monotonic(), 0.0, 0.0))

    def _send(self, v: float, omega: float) -> None:
        if self.vehicle.system is None:
            return
        self.session.send(Setpoint(v, yaw_rate_from_omega(omega)))
        self.setpoints.append(SetpointSample(self.clock.monotonic(), v, omega))
