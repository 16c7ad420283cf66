"""``agvfmu identify``'s excitation: drive a vehicle through steps of speed and yaw rate, and record it.

:class:`Identifier` waits for the vehicle (:class:`~.vehicle.VehicleTracker`), asks for the pose
streams at the highest rate granted (:class:`~.streams.StreamRateNegotiator`, 50 Hz down the
ladder: 40 Hz on ArduPilot), measures the offset of the vehicle's clock with TIMESYNC (the
exchange with the shortest round trip; ArduPilot answers a request with ``tc1`` = its boot
time in ns and ``ts1`` echoed), puts the vehicle in GUIDED and arms it when asked, and then
drives :func:`excitation`, recording every setpoint at its send time and every pose with its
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
import time
from collections.abc import Sequence
from dataclasses import dataclass

from ..core import Response, RoverModel
from ..core.response import relative_pose
from ..errors import AgvfmuError
from ..sim.identification import PoseSample, Recording, SetpointSample
from .ardupilot import GUIDED, Setpoint, mode_name
from .frames import omega_from_yawspeed, speed_from_ned_velocity, yaw_rate_from_omega
from .link import Link, Received, mavlink
from .pose import PoseAssembler
from .streams import StreamRateNegotiator
from .vehicle import OnExit, VehicleTracker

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

_HEARTBEAT_PERIOD = 1.0  # s, our own HEARTBEAT
_TIMESYNC_PERIOD = 0.05  # s between TIMESYNC requests
_STOP_SETPOINTS = 3  # zero setpoints sent on exit, _STOP_PERIOD apart
_STOP_PERIOD = 0.05  # s
_HOLD_WAIT = 2.0  # s to see HOLD in a HEARTBEAT after asking for it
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
    system_id, component_id : int
        Our own MAVLink ids.
    """

    speed: float = 0.5
    yaw_rate: float = 1.0
    space: float = 4.0
    arm: bool = False
    pose_rate: float = 50.0
    setpoint_rate: float = 20.0
    connect_timeout: float = 10.0
    arm_timeout: float = 90.0
    pose_stale: float = 0.5
    heartbeat_timeout: float = 2.0
    timesync_count: int = 10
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


# -- the excitation ------------------------------------------------------------------------


def probe_segments(speed: float, yaw_rate: float) -> tuple[Segment, ...]:
    """At rest, then a yaw-rate step in place: whether the vehicle turns says how it steers."""
    return Segment(0.5, 0.0, 0.0), Segment(1.0, 0.0, yaw_rate)


def main_segments(speed: float, yaw_rate: float, car_like: bool) -> tuple[Segment, ...]:
    """The excitation after the probe (a car-like vehicle is not turned in place again).

    The yaw step's reversal in place; speed steps forward, back twice as long, forward again
    and a stop (the reversals' delays cancel, so it ends where it began); yaw steps and
    reversals at half and at full speed, a stop, the same path in reverse (every speed and yaw
    rate negated, in reverse order) and a stop.
    """
    v, w = speed, yaw_rate
    in_place = ((Segment(1.0, 0.0, -w),) if not car_like else ()) + (Segment(0.8, 0.0, 0.0),)
    steps = (Segment(1.2, v, 0.0), Segment(2.4, -v, 0.0), Segment(1.2, v, 0.0), Segment(0.8, 0.0, 0.0))
    forward = (
        Segment(0.5, 0.5 * v, 0.0), Segment(0.7, 0.5 * v, w), Segment(0.7, 0.5 * v, -w),
        Segment(0.4, v, 0.0), Segment(0.6, v, w), Segment(0.6, v, -w),
    )  # fmt: skip
    back = tuple(Segment(s.duration, -s.v, -s.omega) for s in reversed(forward))
    return (*in_place, *steps, *forward, Segment(0.8, 0.0, 0.0), *back, Segment(1.0, 0.0, 0.0))


def excitation(speed: float, yaw_rate: float, car_like: bool) -> tuple[Segment, ...]:
    """The whole excitation: :func:`probe_segments` then :func:`main_segments`."""
    return probe_segments(speed, yaw_rate) + main_segments(speed, yaw_rate, car_like)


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
        self.vehicle = VehicleTracker(0.0, link.url, c.arm, c.connect_timeout, c.arm_timeout)
        self.streams = StreamRateNegotiator(c.pose_rate)
        self.poses = PoseAssembler()
        self.speed = c.speed
        self.yaw_rate = c.yaw_rate
        self.pose_rate: float | None = None
        self.setpoints: list[SetpointSample] = []
        self.pose_samples: list[PoseSample] = []
        self.car_like = False
        self._start = 0.0
        self._heartbeats = 0
        self._stop_reason: str | None = None
        self._driven = False
        self._person = False  # a person (or a failsafe) changed the mode or disarmed while driving
        self._ned_velocity = (0.0, 0.0)
        self._yawspeed = 0.0
        self._timesync_sent: dict[int, float] = {}
        self._timesync: list[tuple[float, float, int]] = []  # (sent, received, vehicle ns)
        self._timesync_last = -math.inf

    # -- public -------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        """Ask the run to stop (a signal handler may call this): zero setpoints, HOLD, IdentifyError."""
        self._stop_reason = reason

    def run(self) -> Recording:
        """Prepare the vehicle, drive the excitation, and return what was recorded.

        Raises
        ------
        IdentifyError
            The run was stopped: the pose left the square, went stale, the vehicle left GUIDED,
            its heartbeat was lost, or :meth:`request_stop`.
        GatewayError
            No vehicle, or it did not enter GUIDED and arm in time.
        """
        self._start = self.vehicle.started = time.monotonic()
        try:
            self._prepare()
            self._drive()
        finally:
            self._finish()
        return Recording(
            self.setpoints,
            self.pose_samples,
            *self.clock_offset(),
            car_like=self.car_like,
            space=self.config.space,
        )

    def clock_offset(self) -> tuple[float | None, float]:
        """(local monotonic s of the vehicle's time 0, half the round trip s) from the best TIMESYNC."""
        if not self._timesync:
            return None, 0.0
        sent, received, vehicle_ns = min(self._timesync, key=lambda s: s[1] - s[0])
        return 0.5 * (sent + received) - vehicle_ns * 1e-9, 0.5 * (received - sent)

    # -- the phases -------------------------------------------------------------------------

    def _prepare(self) -> None:
        c = self.config
        while True:
            now = time.monotonic()
            self._service(now)
            if self._stop_reason is not None:
                raise IdentifyError(f"stopped before driving: {self._stop_reason}")
            if self._ready(now):
                break
            if not c.arm and self.vehicle.system is not None and now - self._start > c.arm_timeout:
                raise IdentifyError(
                    f"the vehicle was not put in GUIDED and armed within {c.arm_timeout:g} s (--arm does it)"
                )
            self._receive(now + 0.02)
        wp_speed = self.vehicle.wp_speed
        if wp_speed is not None and 0.0 < wp_speed < self.speed:
            log.info("speed %.3g m/s capped at the vehicle's WP_SPEED %.3g m/s", self.speed, wp_speed)
            self.speed = wp_speed
        turn_rate = self.vehicle.turn_rate_max
        if turn_rate is not None and 0.0 < math.radians(turn_rate) < self.yaw_rate:
            log.info(
                "yaw rate %.3g rad/s capped at the vehicle's ATC_STR_RAT_MAX %.3g deg/s",
                self.yaw_rate,
                turn_rate,
            )
            self.yaw_rate = math.radians(turn_rate)
        if not self._timesync:
            log.warning("the vehicle answered no TIMESYNC: the pose delay cannot be measured")

    def _ready(self, now: float) -> bool:
        v = self.vehicle
        if v.system is None or not v.guided_and_armed or self.streams.pending:
            return False
        if (
            len(self._timesync) < self.config.timesync_count
            and len(self._timesync_sent) < 3 * self.config.timesync_count
        ):
            return False
        if not (v.param_settled("WP_SPEED", now) and v.param_settled("ATC_STR_RAT_MAX", now)):
            return False  # the limits' replies may be on the way
        wanted = 0.8 * (self.pose_rate or 1.0)
        return self.poses.age(now) < self.config.pose_stale and self.poses.rate(now) >= wanted

    def _drive(self) -> None:
        latest = self.poses.latest
        assert latest is not None  # _ready saw a fresh pose
        origin = (latest.pose.x, latest.pose.y, latest.pose.theta)
        v, w = self.speed, self.yaw_rate
        plan = list(probe_segments(v, w))
        probed = len(plan)
        log.info("driving the excitation (%.3g m/s, %.3g rad/s, %.3g m square)", v, w, self.config.space)
        period = 1.0 / self.config.setpoint_rate
        begin = time.monotonic()
        k = 0
        while k < len(plan):
            segment = plan[k]
            end = begin + segment.duration
            self._send(segment.v, segment.omega)
            self._driven = True
            repeats = 1
            while True:
                now = time.monotonic()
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
                plan += main_segments(v, w, self.car_like)
        log.info(
            "excitation done in %.1f s",
            time.monotonic() - (self.setpoints[0].time if self.setpoints else 0.0),
        )

    def _probe_says_car_like(self, end: float, yaw_rate: float) -> bool:
        tail = [p.omega for p in self.pose_samples if p.arrival >= end - _PROBE_TAIL]
        if not tail:
            return False
        return sum(abs(w) for w in tail) / len(tail) < _TURNED * abs(yaw_rate)

    def _check(self, now: float, origin: tuple[float, float, float]) -> None:
        """Why driving must stop now (raises IdentifyError), or nothing."""
        c, v = self.config, self.vehicle
        if self._stop_reason is not None:
            raise IdentifyError(f"stopped: {self._stop_reason}")
        if v.heartbeat_age(now) > c.heartbeat_timeout:
            raise IdentifyError("stopped: the vehicle's heartbeat was lost")
        if self.poses.age(now) > c.pose_stale:
            raise IdentifyError(f"stopped: no pose for {c.pose_stale:g} s")
        if v.mode != GUIDED or not v.armed:
            self._person = True
            state = "disarmed" if not v.armed else f"switched to {mode_name(v.mode)}"
            raise IdentifyError(f"stopped: the vehicle was {state} during the excitation")
        latest = self.poses.latest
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
                for i in range(_STOP_SETPOINTS):
                    if i:
                        self._receive(time.monotonic() + _STOP_PERIOD)
                    self._send(0.0, 0.0)
            if not self._person:
                self._leave_in_hold()
        except OSError as error:  # the link itself may be what failed
            log.error("could not stop the vehicle: %s", error)

    def _leave_in_hold(self) -> None:
        """HOLD, if we switched the vehicle to GUIDED or armed it and it is still GUIDED."""
        command = self.vehicle.exit_command(OnExit.HOLD)
        if command is None:
            return
        wanted, message = command
        deadline = time.monotonic() + _HOLD_WAIT
        sent = -math.inf
        while not self.vehicle.exit_done(wanted, message.command):
            now = time.monotonic()
            if now >= deadline or self.link.peer_gone:
                log.warning("the vehicle did not confirm %s (mode %s)", wanted, mode_name(self.vehicle.mode))
                return
            if now - sent >= 0.5:
                self.link.send(message)
                sent = now
            self._receive(min(deadline, now + 0.05))
        log.info("vehicle left in %s", wanted)

    # -- periodic work and receiving ---------------------------------------------------------

    def _service(self, now: float) -> None:
        if now >= self._start + self._heartbeats * _HEARTBEAT_PERIOD:
            self.link.send(
                self.link.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )  # fmt: skip
            self._heartbeats += 1
        requests = self.vehicle.poll(now, prepare=not self._driven)
        system = self.vehicle.system
        if system is None:
            return
        requests = self.streams.poll(now, system) + requests
        if (
            len(self._timesync) < self.config.timesync_count
            and len(self._timesync_sent) < 3 * self.config.timesync_count
            and now - self._timesync_last >= _TIMESYNC_PERIOD
        ):
            stamp = time.monotonic_ns()
            self._timesync_sent[stamp] = time.monotonic()
            self._timesync_last = now
            requests.append(self.link.mav.timesync_encode(0, stamp))
        for message in requests:
            self.link.send(message)

    def _receive(self, deadline: float) -> None:
        if self.link.wait(deadline - time.monotonic()):
            for item in self.link.receive():
                self._handle(item)
            if self.link.peer_gone:
                raise IdentifyError(f"the vehicle closed the connection {self.link.url}")

    def _handle(self, item: Received) -> None:
        msg, arrival = item.message, item.arrival
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and self.vehicle.system is None:
            self.vehicle.identify(source, msg.autopilot, msg.type, arrival)
        if source != self.vehicle.system:
            return
        if kind == "LOCAL_POSITION_NED":
            self._ned_velocity = (float(msg.vx), float(msg.vy))
            if self.poses.position(msg.time_boot_ms, msg.x, msg.y, arrival):
                self._record_pose()
        elif kind == "ATTITUDE":
            self._yawspeed = float(msg.yawspeed)
            if self.poses.attitude(msg.time_boot_ms, msg.yaw, arrival):
                self._record_pose()
        elif kind == "TIMESYNC":
            sent = self._timesync_sent.get(int(msg.ts1))
            if msg.tc1 != 0 and sent is not None:
                self._timesync.append((sent, arrival, int(msg.tc1)))
        elif kind == "COMMAND_ACK" and getattr(msg, "target_system", 0) not in (0, self.config.system_id):
            return  # another ground station's answer
        elif kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.streams.on_ack(msg.result, arrival)
            self.pose_rate = self.streams.accepted_rate
        else:
            self.vehicle.handle(msg, arrival)

    def _record_pose(self) -> None:
        latest = self.poses.latest
        assert latest is not None
        pose = latest.pose
        self.pose_samples.append(
            PoseSample(
                latest.arrival, latest.stamp_ms, pose.x, pose.y, pose.theta,
                speed_from_ned_velocity(*self._ned_velocity, pose.theta), omega_from_yawspeed(self._yawspeed),
            )
        )  # fmt: skip

    def _send(self, v: float, omega: float) -> None:
        system = self.vehicle.system
        if system is None:
            return
        setpoint = Setpoint(v, yaw_rate_from_omega(omega))
        now = time.monotonic()
        self.link.send(setpoint.message(int((now - self._start) * 1000.0), system))
        self.setpoints.append(SetpointSample(now, v, omega))
