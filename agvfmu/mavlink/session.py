"""The vehicle session: one link to one ArduPilot Rover, shared by the gateway and identify.

Everything between the link and a program that moves the vehicle lives here, once::

    Link.receive --> VehicleSession.handle --+--> VehicleTracker (identity, mode, armed, texts, limits)
                                             +--> PoseAssembler (position + attitude -> pose, in order)
                                             +--> StreamRateNegotiator (rate acks)
                                             +--> TimeSync (the vehicle's clock)
    VehicleSession.service(now): our HEARTBEAT, parameter/mode/arming requests, rate requests, TIMESYNC
    VehicleSession.motion_cause(now): the one policy for "may the vehicle move now"
    VehicleSession.send / stop / leave: setpoints, explicit zeros, and what the vehicle is left in

The policy (:meth:`VehicleSession.motion_cause`, and the refusals :meth:`VehicleSession.service`
raises before anything is sent that could move the vehicle):

- only a vehicle that says it is an ArduPilot Rover (autopilot ARDUPILOTMEGA, type GROUND_ROVER;
  a boat, SURFACE_BOAT, only with ``allow_boat``) is commanded; anything else is refused at its
  first HEARTBEAT, with what it is named, and it is never sent a mode change, an arming or a
  setpoint;
- the speed and turn-rate limits must be known, finite and > 0 (given, or the vehicle's WP_SPEED
  and ATC_STR_RAT_MAX) before GUIDED or arming is asked for and before any setpoint; a vehicle
  that reports 0 (no limit) or nothing is refused unless the limit is given;
- every new pose is checked (finite; no jump beyond ``speed_max * dt + jump_margin``), older poses
  never replace newer ones (the vehicle's ``time_boot_ms`` orders them), and a pose is stale when
  it is old by its arrival or by the vehicle's own clock (TIMESYNC, else the fastest delivery
  seen);
- the control rate is the pose rate the vehicle granted, or the rate measured when it answered
  no rate request.
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .ardupilot import GUIDED, Setpoint, mode_name
from .clock import Clock
from .control import Limits
from .link import Link, Received, mavlink
from .pose import PoseAssembler, StampedPose
from .safety import FaultLimits, FaultWatch
from .streams import StreamRateNegotiator
from .vehicle import GatewayError, OnExit, VehicleTracker

__all__ = ["SessionConfig", "SessionCounters", "TimeSync", "VehicleSession", "vehicle_kind"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_HEARTBEAT_PERIOD = 1.0  # s, our own HEARTBEAT
_EXIT_WAIT = 1.5  # s for the vehicle to confirm the exit mode (the command repeated every 0.5 s)
_EXIT_RETRY = 0.5
_RATE_WINDOW = 1.0  # s of poses over which an unanswered stream's rate is measured
_DELAY_WINDOW = 50
"""Poses over which the link's delay is taken (their median): two seconds at 25 Hz."""


@dataclass(frozen=True)
class SessionConfig:
    """How the session talks to the vehicle; s, Hz, m/s, rad/s (a limit of 0: the vehicle's own).

    Attributes
    ----------
    arm : bool
        Ask for GUIDED and arming (once the vehicle is known to be a rover with known limits).
    allow_boat : bool
        Also command an ArduPilot Rover that says it is a boat (MAV_TYPE_SURFACE_BOAT).
    speed_max, yaw_rate_max : float
        Limits on what the vehicle is asked, m/s and rad/s; 0 takes the vehicle's WP_SPEED and
        ATC_STR_RAT_MAX; a given limit above the vehicle's is lowered to it.
    pose_rate : float
        Rate asked for LOCAL_POSITION_NED and ATTITUDE, Hz (lower rates tried on DENIED).
    pose_stale, heartbeat_timeout : float
        A pose older than this (by arrival or by the vehicle's clock), or a heartbeat older than
        this, forbids motion.
    connect_timeout, arm_timeout : float
        Give up without a vehicle HEARTBEAT, or (``arm``) without GUIDED and armed, this long.
    jump_margin : float
        m a pose may move beyond what the speed limit allows between two poses.
    target_system : int
        The vehicle's system id; 0 takes the first autopilot heard (on a link with several
        vehicles, or anything else that sends well-formed HEARTBEATs, name it). The vehicle is
        always its system's autopilot component (MAV_COMP_ID_AUTOPILOT1, as ArduPilot's).
    system_id, component_id : int
        Our own MAVLink ids.
    """

    arm: bool = False
    allow_boat: bool = False
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0
    pose_rate: float = 25.0
    pose_stale: float = 0.5
    heartbeat_timeout: float = 2.0
    connect_timeout: float = 10.0
    arm_timeout: float = 90.0
    jump_margin: float = FaultLimits.jump_margin
    target_system: int = 0
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        for name in ("pose_rate", "pose_stale", "heartbeat_timeout", "connect_timeout", "arm_timeout",
                     "jump_margin"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name in ("speed_max", "yaw_rate_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0 (0 = the vehicle's own), got {value!r}")
        if not (1 <= self.system_id <= 255 and 0 <= self.component_id <= 255):
            raise ValueError("system_id must be in 1..255 and component_id in 0..255")
        if not 0 <= self.target_system <= 255:
            raise ValueError(
                f"target_system must be in 0..255 (0 = the first heard), got {self.target_system!r}"
            )


@dataclass
class SessionCounters:
    """What the session ignored, and why."""

    foreign: int = 0
    """Messages from systems other than the vehicle's."""
    early: int = 0
    """Messages before the vehicle's first HEARTBEAT."""
    other_components: int = 0
    """Messages from other components of the vehicle's system."""
    old_poses: int = 0
    """Pose halves older than the newest pose (a delayed duplicate, a second route)."""


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return str(entry.name) if entry is not None else f"{enum} {value}"


def vehicle_kind(autopilot: int, mav_type: int) -> str:
    """``"MAV_TYPE_QUADROTOR (autopilot MAV_AUTOPILOT_ARDUPILOTMEGA)"``: what a HEARTBEAT says it is."""
    return f"{_enum_name('MAV_TYPE', mav_type)} (autopilot {_enum_name('MAV_AUTOPILOT', autopilot)})"


class TimeSync:
    """The vehicle's clock against ours, from TIMESYNC exchanges (ArduPilot answers ``tc1`` = its
    boot time in ns with our ``ts1`` echoed).

    The estimate is the exchange with the shortest round trip among the latest ``window``; requests
    go out every ``fast_period`` s until ``count`` answers came, then every ``slow_period`` s.
    """

    def __init__(
        self, count: int = 10, fast_period: float = 0.05, slow_period: float = 1.0, window: int = 30
    ) -> None:
        self.count = count
        self.fast_period = fast_period
        self.slow_period = slow_period
        self.window = window
        self.samples: list[tuple[float, float, int]] = []
        """(sent, received, vehicle ns) of each answered exchange, local s."""
        self.sent = 0
        self._pending: dict[int, float] = {}
        self._last = -math.inf
        self._stamp = 0

    def request(self, now: float, mav: Any) -> Any | None:
        """The TIMESYNC to send at ``now`` (local s), or None."""
        period = self.fast_period if len(self.samples) < self.count else self.slow_period
        if now - self._last < period or (len(self.samples) < self.count and self.sent >= 3 * self.count):
            return None
        self._stamp = max(self._stamp + 1, int(now * 1e9))
        self._pending[self._stamp] = now
        if len(self._pending) > 64:
            self._pending.pop(next(iter(self._pending)))
        self._last = now
        self.sent += 1
        return mav.timesync_encode(0, self._stamp)

    def on_message(self, tc1: int, ts1: int, arrival: float) -> bool:
        """A TIMESYNC from the vehicle; True when it answered one of ours."""
        sent = self._pending.pop(int(ts1), None) if tc1 != 0 else None
        if sent is None:
            return False
        self.samples.append((sent, arrival, int(tc1)))
        del self.samples[: -self.window]
        return True

    @property
    def settled(self) -> bool:
        """Whether the first ``count`` answers came (or the requests for them were given up)."""
        return len(self.samples) >= self.count or self.sent >= 3 * self.count

    def offset(self) -> tuple[float | None, float]:
        """(local s at the vehicle's time 0, half the round trip s) of the best exchange, or (None, 0)."""
        if not self.samples:
            return None, 0.0
        sent, received, vehicle_ns = min(self.samples, key=lambda s: s[1] - s[0])
        return 0.5 * (sent + received) - vehicle_ns * 1e-9, 0.5 * (received - sent)


class VehicleSession:
    """One vehicle over one link: identity, limits, poses, rates, clock, and the policy for motion.

    Parameters
    ----------
    link : Link
        Open MAVLink link (owned by the caller).
    config : SessionConfig
    on_pose : callable, optional
        Called with every new pose, once it has been checked (identify records them).

    Notes
    -----
    Time is the link's clock (:attr:`Link.clock`: the wall clock, or a :class:`~.simtime.SimClock`).
    """

    def __init__(
        self, link: Link, config: SessionConfig | None = None,
        on_pose: Callable[[StampedPose], None] | None = None,
    ) -> None:  # fmt: skip
        self.link = link
        self.config = config or SessionConfig()
        self.clock: Clock = link.clock
        c = self.config
        self.vehicle = VehicleTracker(0.0, link.url, c.arm, c.connect_timeout, c.arm_timeout)
        self.poses = PoseAssembler()
        self.streams = StreamRateNegotiator(c.pose_rate)
        self.timesync = TimeSync()
        self.counters = SessionCounters()
        self.fault: str | None = None
        """The pose fault (non-finite, a jump) that forbids any further motion; None if none."""
        self.setpoints = 0
        self.zero_setpoints = 0
        self.started = 0.0
        self._heartbeats = 0
        self._faults = FaultWatch(FaultLimits(jump_margin=c.jump_margin))
        self._limits: Limits | None = None
        self._rate_done_at: float | None = None  # when the rate negotiation ended
        self._delivery = math.inf  # the smallest arrival - stamp seen, s (the vehicle clock without TIMESYNC)
        self._deliveries: deque[float] = deque(maxlen=_DELAY_WINDOW)  # arrival - stamp of recent poses, s
        self._on_pose = on_pose
        self._refusal: GatewayError | None = None  # once refused, always refused

    # -- starting and the periodic work ---------------------------------------------------------

    def start(self) -> float:
        """The session begins now (the connect timeout counts from here); returns the time, s."""
        self.started = self.vehicle.started = self.clock.monotonic()
        return self.started

    def service(self, now: float, prepare: bool = True) -> None:
        """The periodic sends at ``now``: HEARTBEAT, parameter requests, GUIDED and arming (when
        ``prepare`` and allowed), rate requests, TIMESYNC.

        Raises
        ------
        GatewayError
            No vehicle within the connect timeout; a vehicle that is not a rover; a limit that is
            not known, finite and > 0 once the vehicle has answered; no GUIDED and armed in time.
        """
        if self._refusal is not None:
            raise self._refusal
        if now >= self.started + self._heartbeats * _HEARTBEAT_PERIOD:
            self.link.send(
                self.link.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )  # fmt: skip
            self._heartbeats += 1
        limits_ok = self.vehicle.system is not None and self.limits_cause(now) is None
        requests = self.vehicle.poll(now, prepare=prepare and limits_ok)
        system = self.vehicle.system
        if system is not None:
            requests = self.streams.poll(now, system) + requests
            sync = self.timesync.request(now, self.link.mav)
            if sync is not None:
                requests.append(sync)
        for message in requests:
            self.link.send(message)
        if self._rate_done_at is None and system is not None and not self.streams.pending:
            self._rate_done_at = now

    def next_service(self) -> float:
        """Local s by which :meth:`service` wants to run again (our heartbeat; the rest is polled)."""
        return self.started + self._heartbeats * _HEARTBEAT_PERIOD

    # -- receiving: the one place --------------------------------------------------------------

    def pump(self, deadline: float) -> bool:
        """Wait for input until ``deadline`` (local s) and handle it; True when something came.

        Raises GatewayError when the vehicle's end of a stream link closed, or a refusal.
        """
        if not self.link.wait(deadline - self.clock.monotonic()):
            return False
        for item in self.link.receive():
            self.handle(item)
        if self.link.peer_gone:
            raise GatewayError(f"the vehicle closed the connection {self.link.url}")
        return True

    def handle(self, item: Received) -> Any | None:
        """Route one message; returns it when it is the vehicle's and not taken by the session."""
        msg, arrival = item.message, item.arrival
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        vehicle = self.vehicle
        target = self.config.target_system
        autopilot_component = source[1] == mavlink.MAV_COMP_ID_AUTOPILOT1
        if (
            kind == "HEARTBEAT"
            and vehicle.system is None
            and autopilot_component
            and target in (0, source[0])
        ):
            if vehicle.identify(source, msg.autopilot, msg.type, arrival):
                self._check_kind(msg.autopilot, msg.type)
        if source != vehicle.system:
            if vehicle.system is None:
                self.counters.early += 1
            elif source[0] != vehicle.system[0]:
                self.counters.foreign += 1
            else:
                self.counters.other_components += 1
            return None
        if kind in ("COMMAND_ACK", "TIMESYNC") and getattr(msg, "target_system", 0) not in (
            0, self.config.system_id,
        ):  # fmt: skip
            return None  # another ground station's answer
        if kind == "LOCAL_POSITION_NED":
            self._pose(self.poses.position(msg.time_boot_ms, msg.x, msg.y, arrival, msg.vx, msg.vy))
        elif kind == "ATTITUDE":
            self._pose(self.poses.attitude(msg.time_boot_ms, msg.yaw, arrival, msg.yawspeed))
        elif kind == "TIMESYNC":
            self.timesync.on_message(int(msg.tc1), int(msg.ts1), arrival)
        elif kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.streams.on_ack(msg.result, arrival)
        else:
            vehicle.handle(msg, arrival)
        return msg

    def _check_kind(self, autopilot: int, mav_type: int) -> None:
        rover = autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and (
            mav_type == mavlink.MAV_TYPE_GROUND_ROVER
            or (self.config.allow_boat and mav_type == mavlink.MAV_TYPE_SURFACE_BOAT)
        )
        if rover:
            return
        system = self.vehicle.system
        assert system is not None
        boat = (
            " (a boat: --allow-boat)"
            if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and mav_type == mavlink.MAV_TYPE_SURFACE_BOAT
            else ""
        )
        self._refusal = GatewayError(
            f"system {system[0]} component {system[1]} is {vehicle_kind(autopilot, mav_type)}, not an "
            f"ArduPilot Rover{boat}: refused, nothing was sent to it"
        )
        raise self._refusal

    def _pose(self, completed: bool) -> None:
        if not completed:
            return
        latest = self.poses.latest
        assert latest is not None
        self._delivery = min(self._delivery, latest.arrival - latest.stamp_ms * 1e-3)
        self._deliveries.append(latest.arrival - latest.stamp_ms * 1e-3)
        limits = self._limits
        fault = self._faults.pose(latest, limits.speed_max if limits is not None else None)
        if fault is not None and self.fault is None:
            self.fault = fault
            log.error("fault: %s", fault)
        if self._on_pose is not None:
            self._on_pose(latest)

    # -- what is known ----------------------------------------------------------------------------

    @property
    def limits(self) -> Limits | None:
        """The limits in force (speed m/s, yaw rate rad/s), once known; None before."""
        return self._limits

    def limits_cause(self, now: float) -> str | None:
        """Why the limits are not known yet (a waiting state), or None once they are.

        Raises GatewayError once the vehicle answered (or gave up answering) with a limit that
        is not finite and > 0 and none was given: the refusal names the parameter and the flag.
        """
        if self._limits is not None:
            return None
        c, vehicle = self.config, self.vehicle
        speed = self._limit(
            "WP_SPEED", vehicle.wp_speed, c.speed_max, 1.0, "m/s", "--speed-max", now,
        )  # fmt: skip
        if isinstance(speed, str):
            return speed
        turn = self._limit(
            "ATC_STR_RAT_MAX", vehicle.turn_rate_max, c.yaw_rate_max, math.pi / 180.0, "deg/s",
            "--yaw-rate-max", now,
        )  # fmt: skip
        if isinstance(turn, str):
            return turn
        self._limits = Limits(speed, turn)
        log.info("limits: speed %.3g m/s, yaw rate %.3g rad/s", speed, turn)
        return None

    def _limit(
        self, name: str, reported: float | None, given: float, to_si: float, unit: str, flag: str, now: float
    ) -> float | str:
        """The limit (SI) from what was given and what the vehicle reported, a waiting state, or a refusal."""
        if reported is None and not self.vehicle.param_settled(name, now):
            return f"waiting for {name}"
        usable = reported is not None and math.isfinite(reported) and reported > 0.0
        if given > 0.0:
            return min(given, reported * to_si) if usable and reported is not None else given
        if usable and reported is not None:
            return reported * to_si
        said = f"did not report {name}" if reported is None else f"reports {name} = {reported!r} {unit}"
        meaning = " (no limit)" if reported == 0.0 else ""
        self._refusal = GatewayError(
            f"the vehicle {said}{meaning}: a limit that is known, finite and > 0 is needed before moving it; "
            f"give it with {flag}"
        )
        raise self._refusal

    def pose_rate(self, now: float) -> float | None:
        """The pose rate (Hz) to control at: granted, or measured when no request was answered; None
        while it is not known yet."""
        if self.vehicle.system is None or self.streams.pending or self._rate_done_at is None:
            return None
        granted = self.streams.accepted_rate
        if granted is not None:
            return granted
        if now - self._rate_done_at < _RATE_WINDOW:
            return None
        arrivals = [t for t in self.poses.arrivals if now - t <= 2.0 * _RATE_WINDOW]
        if len(arrivals) < 3:
            return None
        interval = statistics.median(b - a for a, b in zip(arrivals, arrivals[1:], strict=False))
        return 1.0 / interval if interval > 0.0 else None

    def vehicle_time(self, now: float) -> float | None:
        """The vehicle's clock at local ``now``, s (TIMESYNC, else the fastest pose delivery seen)."""
        offset, _ = self.timesync.offset()
        if offset is not None:
            return now - offset
        if math.isfinite(self._delivery):
            return now - self._delivery
        return None

    def link_delay(self) -> float | None:
        """s from a pose's measurement to its arrival here, over the recent poses (their median), on
        the vehicle's clock as TIMESYNC gives it; None without TIMESYNC or poses. It is what a
        vehicle file's ``pose_delay`` measures (identify takes it the same way), so the difference
        is what this link adds to the delays the file was identified over."""
        offset, _ = self.timesync.offset()
        if offset is None or not self._deliveries:
            return None
        return statistics.median(self._deliveries) - offset

    def pose_age(self, now: float) -> float:
        """s since the latest pose: the larger of its arrival's age and its age on the vehicle's clock."""
        latest = self.poses.latest
        if latest is None:
            return math.inf
        age = now - latest.arrival
        vehicle_now = self.vehicle_time(now)
        if vehicle_now is not None:
            age = max(age, vehicle_now - latest.stamp_ms * 1e-3)
        return age

    # -- the policy -----------------------------------------------------------------------------

    def motion_cause(self, now: float) -> str | None:
        """Why the vehicle may not be moved at ``now`` (a waiting or stopping state), or None when it may."""
        vehicle, c = self.vehicle, self.config
        if self._refusal is not None:
            raise self._refusal
        if self.fault is not None:
            return self.fault
        if vehicle.system is None:
            return "no vehicle"
        if vehicle.heartbeat_age(now) > c.heartbeat_timeout:
            return "vehicle heartbeat lost"
        cause = self.limits_cause(now)
        if cause is not None:
            return cause
        if self.pose_rate(now) is None:
            return "waiting for the pose rate"
        if self.poses.latest is None:
            return "no pose yet"
        if self.pose_age(now) > c.pose_stale:
            return "pose stale"
        if vehicle.mode != GUIDED:
            return f"mode {mode_name(vehicle.mode)}, not GUIDED"
        if not vehicle.armed:
            return "disarmed"
        return None

    # -- sending ---------------------------------------------------------------------------------

    def send(self, setpoint: Setpoint) -> None:
        """Send a setpoint to the vehicle (nothing before it is known, nor a moving one while motion
        is forbidden by a fault: zeros always go)."""
        target = self.vehicle.system
        moving = not setpoint.is_zero
        if target is None or (moving and (self.fault is not None or self._refusal is not None)):
            return
        now = self.clock.monotonic()
        self.link.send(setpoint.message(int((now - self.started) * 1000.0), target))
        self.setpoints += 1
        if setpoint.is_zero:
            self.zero_setpoints += 1

    def stop(self, count: int, period: float, on_send: Callable[[], None] | None = None) -> None:
        """``count`` explicit zero setpoints, ``period`` s apart (the input handled meanwhile);
        ``on_send()`` after each one (identify records them)."""
        for i in range(count):
            if i:
                self._pump_for(period)
            self.send(Setpoint(0.0, 0.0))
            if on_send is not None:
                on_send()

    def _pump_for(self, seconds: float) -> None:
        """Handle input for ``seconds`` (a refusal or a closed link no longer matters: the stop goes on)."""
        deadline = self.clock.monotonic() + seconds
        while True:
            now = self.clock.monotonic()
            if now >= deadline:
                return
            if self.link.peer_gone:
                self.clock.sleep(deadline - now)
                return
            if self.link.wait(deadline - now):
                for item in self.link.receive():
                    self._handle_quietly(item)

    def _handle_quietly(self, item: Received) -> None:
        try:
            self.handle(item)
        except GatewayError as error:  # a refusal while stopping: the stop goes on
            log.debug("while stopping: %s", error)

    def leave(self, on_exit: OnExit) -> str | None:
        """Undo our own mode change or arming as ``on_exit`` says; what the vehicle was left in, if asked."""
        command = self.vehicle.exit_command(on_exit)
        if command is None:
            return None
        wanted, message = command
        log.info("leaving the vehicle %s (--on-exit %s)", wanted, on_exit.value)
        deadline = self.clock.monotonic() + _EXIT_WAIT
        sent = -math.inf
        while not self.vehicle.exit_done(wanted, message.command):
            now = self.clock.monotonic()
            if now >= deadline or self.link.peer_gone:
                log.warning("the vehicle did not confirm %s (mode %s)", wanted, mode_name(self.vehicle.mode))
                return None
            if now - sent >= _EXIT_RETRY:
                self.link.send(message)
                sent = now
            if self.link.wait(min(deadline, sent + _EXIT_RETRY) - now):
                for item in self.link.receive():
                    self._handle_quietly(item)
        log.info("vehicle left %s", wanted)
        return wanted

    def left_in(self) -> str:
        """The vehicle's mode and armed state as last heard (``"HOLD, armed"``)."""
        v = self.vehicle
        return f"{mode_name(v.mode)}, {'armed' if v.armed else 'disarmed'}"
