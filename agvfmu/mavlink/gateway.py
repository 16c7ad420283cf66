"""The MAVLink gateway: the backstepping law drives an ArduPilot Rover in GUIDED mode.

The gateway composes parts that each do one job, in one loop (the MAVProxy split: every
incoming message is handled in one place, :meth:`Gateway._handle`, and setpoints go out from
one paced control tick, :meth:`Gateway._tick`)::

    Link.receive() --Received--> _handle --+--> VehicleTracker   (heartbeat, mode, armed, texts)
                                           +--> PoseAssembler    (position + attitude -> pose)
                                           +--> StreamRateNegotiator (rate acks)
    ControlClock.take(now, fresh pose) --Tick--> _tick:
        SafetyRules.stop_cause -> decide -> track: ReferenceClock -> law -> body_setpoint
                                            stop:  ZERO setpoint
        --> Setpoint --> Link.send;  the row --> FlightLog
    periodic: VehicleTracker.poll (WP_SPEED, GUIDED, arming, timeouts),
              StreamRateNegotiator.poll (SET_MESSAGE_INTERVAL), our HEARTBEAT at 1 Hz

Safety (:mod:`.safety`): once engaged, every tick whose pose is stale, whose vehicle heartbeat
is lost, whose vehicle is not in GUIDED or not armed sends an explicit zero setpoint and says
why; so do SIGINT/SIGTERM (through :meth:`Gateway.request_stop`), the end of the run and any
exception. When the cause clears, tracking resumes with the reference's clock re-anchored where
it stopped, so it does not jump (:mod:`.clock`). A fault (:class:`~.safety.FaultWatch`: a
non-finite or impossible pose, a non-finite law output, a diverging loop, commands pinned at
their limits) ends the run: zero setpoints, and :attr:`GatewayResult.fault` says which.

The gateway engages only once the limits it commands within are known: the speed limit
(``speed_max``, else the vehicle's WP_SPEED), the yaw-rate limit (``yaw_rate_max``, else the
vehicle's ATC_STR_RAT_MAX, else :data:`DEFAULT_YAW_RATE_MAX`) and the pose rate the vehicle
granted (the control rate is lowered to it). When it ends, it leaves the vehicle stopped and,
by default, undoes its own mode change or arming (``on_exit``, :class:`~.vehicle.OnExit`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core import ReferenceSample, Response, TrackerOutput
from ..core.trajectory import Reference
from .ardupilot import Setpoint, mode_name
from .clock import ControlClock, ReferenceClock, Tick
from .compensate import Compensator, check_turns
from .control import Law, Limits, body_setpoint
from .flightlog import LOG_COLUMNS, FlightLog
from .frames import Pose, yaw_rate_from_omega
from .link import Link, Received, mavlink
from .plan import TrackingPlan, place_reference
from .pose import PoseAssembler, StampedPose
from .safety import FINAL_STOP_SETPOINTS, ZERO, Action, Decision, FaultLimits, FaultWatch, SafetyRules, decide
from .streams import StreamRateNegotiator
from .vehicle import GatewayError, OnExit, VehicleTracker

__all__ = [
    "GatewayConfig", "GatewayError", "GatewayResult", "GatewayStatus", "Gateway", "LOG_COLUMNS", "OnExit",
    "DEFAULT_YAW_RATE_MAX",
]  # fmt: skip

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_HEARTBEAT_PERIOD = 1.0  # s, the gateway's own HEARTBEAT
_EXIT_WAIT = 1.5  # s for the vehicle to confirm the exit mode (the command repeated every 0.5 s)
_EXIT_RETRY = 0.5

DEFAULT_YAW_RATE_MAX = 2.0
"""rad/s: the yaw-rate limit when none is given and the vehicle reports no ATC_STR_RAT_MAX (or 0)."""


@dataclass(frozen=True)
class GatewayConfig:
    """How the gateway runs; times in s, rates in Hz, limits in m/s and rad/s (0 = none).

    Attributes
    ----------
    rate : float
        Control rate: one setpoint per slot of 1/rate s.
    pose_rate : float
        Rate asked for LOCAL_POSITION_NED and ATTITUDE (0 = the control rate); lower rates are
        tried when the vehicle DENIES it.
    duration : float
        Reference time to track before stopping and exiting (0 = until stopped).
    arm : bool
        Set GUIDED and arm the vehicle (retrying while it refuses); otherwise wait for a person.
    absolute : bool
        Take the reference as given in local NED coordinates instead of relative to the vehicle.
    pose_stale, heartbeat_timeout : float
        Stop when the pose is older, or the vehicle's heartbeat is older, than this.
    connect_timeout, arm_timeout : float
        Give up when no vehicle heartbeat comes, or the vehicle has not armed, within this.
    speed_max, yaw_rate_max : float
        Limits on the setpoint, m/s and rad/s (one factor for both, so the curvature is kept).
        speed_max = 0 takes the vehicle's WP_SPEED (the gateway waits for it before engaging);
        a speed_max above WP_SPEED is lowered to it. yaw_rate_max = 0 takes the vehicle's
        ATC_STR_RAT_MAX, else :data:`DEFAULT_YAW_RATE_MAX`; a yaw_rate_max given is used as it is.
    max_error, pinned_time : float
        The faults that end the run (:class:`~.safety.FaultLimits`): m of position error, and s
        at the limits.
    on_exit : OnExit
        What to leave the vehicle in at the end (default: HOLD if the gateway switched it to
        GUIDED or armed it).
    response : Response or None
        The vehicle's measured response (a vehicle file from ``agvfmu identify``): the law's
        command is mapped to what the vehicle delivers (:mod:`.compensate`), and a trajectory
        tighter than its turning radius is refused. None: nothing is known of it.
    predict : bool
        Feed the law the pose predicted to the instant the setpoint acts (needs ``response``).
    system_id, component_id : int
        The gateway's own MAVLink ids (default: system 1, onboard computer).
    """

    rate: float = 25.0
    pose_rate: float = 0.0
    duration: float = 0.0
    arm: bool = False
    absolute: bool = False
    pose_stale: float = 0.5
    heartbeat_timeout: float = 2.0
    connect_timeout: float = 10.0
    arm_timeout: float = 90.0
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0
    max_error: float = FaultLimits.max_error
    pinned_time: float = FaultLimits.pinned_time
    on_exit: OnExit = OnExit.HOLD
    response: Response | None = None
    predict: bool = False
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        for name in (
            "rate", "pose_stale", "heartbeat_timeout", "connect_timeout", "arm_timeout", "max_error",
            "pinned_time",
        ):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name in ("pose_rate", "duration", "speed_max", "yaw_rate_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not (1 <= self.system_id <= 255 and 0 <= self.component_id <= 255):
            raise ValueError("system_id must be in 1..255 and component_id in 0..255")

        if self.predict and self.response is None:
            raise ValueError("prediction needs the vehicle's response (a vehicle file)")
        if not isinstance(self.on_exit, OnExit):
            raise ValueError(f"on_exit must be one of {[e.value for e in OnExit]}, got {self.on_exit!r}")

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    @property
    def fault_limits(self) -> FaultLimits:
        return FaultLimits(max_error=self.max_error, pinned_time=self.pinned_time)


@dataclass
class GatewayStatus:
    """A snapshot for a status line."""

    state: str = "connecting"
    mode: str = "unknown"
    armed: bool = False
    x_e: float = math.nan
    y_e: float = math.nan
    theta_e: float = math.nan
    v: float = 0.0
    omega: float = 0.0
    pose_rate: float = 0.0
    statustext: str = ""


@dataclass
class GatewayResult:
    """What a run did."""

    reason: str
    ticks: int = 0
    setpoints: int = 0
    zero_setpoints: int = 0
    engaged: bool = False
    fault: str | None = None
    """The fault that ended the run (see :class:`~.safety.FaultWatch`), None if none did."""
    pose_rate: float | None = None
    """The pose rate the vehicle accepted, Hz (None if it never acknowledged one)."""
    control_rate: float = 0.0
    """Hz, the control rate used (the configured one, lowered to the granted pose rate)."""
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0
    """The limits in force at the end, m/s and rad/s."""
    left_in: str = ""
    """What the vehicle was left in: its mode and armed state as last heard (``"HOLD, armed"``)."""
    latencies: list[float] = field(default_factory=list)
    """Pose arrival to setpoint sent, s, for each pose-triggered tracking tick."""
    counters: dict[str, int] = field(default_factory=dict)
    foreign: int = 0
    """Messages from systems other than the vehicle's, ignored."""
    early: int = 0
    """Messages that came before the vehicle's first HEARTBEAT, ignored."""
    other_components: int = 0
    """Messages from other components of the vehicle's system, ignored."""


class Gateway:
    """Drive a MAVLink vehicle along a plan with a law.

    Parameters
    ----------
    link : Link
        Open MAVLink link to the vehicle (owned by the caller).
    plan : TrackingPlan
    law : Law
        :class:`~.control.InProcessLaw` or :class:`~.control.FMULaw` (owned by the caller).
    config : GatewayConfig
    log_path : Path, optional
        CSV with one row per control tick, columns :data:`LOG_COLUMNS`.
    """

    def __init__(
        self,
        link: Link,
        plan: TrackingPlan,
        law: Law,
        config: GatewayConfig | None = None,
        log_path: Path | None = None,
    ) -> None:
        self.link = link
        self.plan = plan
        self.law = law
        self.config = config or GatewayConfig()
        c = self.config
        self.vehicle_geometry = plan.scenario.tracker_vehicle()
        self.log_path = log_path
        self.status = GatewayStatus()
        self._stop_reason: str | None = None
        self._result = GatewayResult(reason="")
        self._rules = SafetyRules(c.pose_stale, c.heartbeat_timeout)
        self._faults = FaultWatch(c.fault_limits)
        self._checked: StampedPose | None = None  # the latest pose the fault watch saw
        self._start = 0.0
        self.vehicle = VehicleTracker(0.0, link.url, c.arm, c.connect_timeout, c.arm_timeout)
        self.poses = PoseAssembler()
        self.streams = StreamRateNegotiator(c.pose_rate or c.rate)
        self.clock = ControlClock(c.rate)
        self._rate_settled = False
        self.reference_clock = ReferenceClock()
        self._reference: Reference | None = None
        self._state = "connecting"
        self._log = FlightLog(log_path)
        self.compensator = Compensator(c.response, c.predict)
        self._sample_time = 0.0  # the reference time of the latest sample the law was given, s
        check_turns(plan.reference(), c.response)

    # -- public -------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop (a signal handler may call this): it sends a stop and returns."""
        self._stop_reason = reason

    def run(self) -> GatewayResult:
        """Run until the duration is tracked, :meth:`request_stop`, or an error; always stops."""
        start = time.monotonic()
        self._start = self.vehicle.started = start
        self.clock.start(start)
        heartbeats = 0
        with self._log:
            try:
                while self._stop_reason is None:
                    now = time.monotonic()
                    if now >= start + heartbeats * _HEARTBEAT_PERIOD:
                        self._send_heartbeat()
                        heartbeats += 1
                    self._housekeeping(now)
                    wake = min(
                        self.clock.deadline(self.poses.fresh is not None),
                        start + heartbeats * _HEARTBEAT_PERIOD,
                    )
                    if self.link.wait(wake - now):
                        for item in self.link.receive():
                            self._handle(item)
                        if self.link.peer_gone:
                            raise GatewayError(f"the vehicle closed the connection {self.link.url}")
                    now = time.monotonic()
                    fresh = self.poses.fresh
                    tick = self.clock.take(now, fresh.arrival if fresh is not None else None)
                    if tick is not None:
                        self._tick(now, tick)
            except BaseException as error:
                reason = "interrupted" if isinstance(error, KeyboardInterrupt) else f"error: {error}"
                self._final_stop(reason)
                raise
            else:
                self._final_stop(self._stop_reason or "stopped")
        return self._result

    def _fail(self, fault: str) -> None:
        """A fault: the run ends (zero setpoints now, the final stop after)."""
        if self._result.fault is None:
            self._result.fault = fault
            log.error("fault: %s", fault)
        self._stop_reason = self._stop_reason or fault

    # -- receiving: the one place -------------------------------------------------------

    def _handle(self, item: Received) -> None:
        msg, arrival = item.message, item.arrival
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and self.vehicle.system is None:
            self.vehicle.identify(source, msg.autopilot, msg.type, arrival)
        if source != self.vehicle.system:
            if self.vehicle.system is None:
                self._result.early += 1
            elif source[0] != self.vehicle.system[0]:
                self._result.foreign += 1
            else:
                self._result.other_components += 1
            return
        if kind == "COMMAND_ACK" and getattr(msg, "target_system", 0) not in (0, self.config.system_id):
            return  # another ground station's answer
        if kind == "LOCAL_POSITION_NED":
            self.poses.position(msg.time_boot_ms, msg.x, msg.y, arrival)
        elif kind == "ATTITUDE":
            self.poses.attitude(msg.time_boot_ms, msg.yaw, arrival)
        elif kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.streams.on_ack(msg.result, arrival)
            self._result.pose_rate = self.streams.accepted_rate
        else:
            self.vehicle.handle(msg, arrival)
            self.status.mode, self.status.armed = mode_name(self.vehicle.mode), self.vehicle.armed
            self.status.statustext = self.vehicle.last_text

    # -- periodic work --------------------------------------------------------------------

    def _housekeeping(self, now: float) -> None:
        requests = self.vehicle.poll(now, prepare=not self._result.engaged)
        if self.vehicle.system is not None:
            requests = self.streams.poll(now, self.vehicle.system) + requests
        for message in requests:
            self.link.send(message)
        if not self._rate_settled and self.vehicle.system is not None and not self.streams.pending:
            self._settle_rate(now)

    def _settle_rate(self, now: float) -> None:
        """The pose rate is negotiated: a control rate above the granted pose rate is lowered to it."""
        self._rate_settled = True
        granted = self.streams.accepted_rate
        if granted is not None and granted < self.clock.rate:
            log.warning(
                "control rate lowered from %g Hz to %g Hz, the pose rate the vehicle granted",
                self.clock.rate, granted,
            )  # fmt: skip
            self.clock = ControlClock(granted)
            self.clock.start(now)
        self._result.control_rate = self.clock.rate

    def _not_ready(self, now: float) -> str | None:
        """Why the gateway may not engage yet although nothing forbids motion: a limit not known."""
        c, vehicle = self.config, self.vehicle
        if c.speed_max <= 0.0 and vehicle.wp_speed is None:
            if vehicle.param_settled("WP_SPEED", now):
                raise GatewayError("the vehicle did not report WP_SPEED: give the speed limit (--speed-max)")
            return "waiting for WP_SPEED"
        if c.yaw_rate_max <= 0.0 and not vehicle.param_settled("ATC_STR_RAT_MAX", now):
            return "waiting for ATC_STR_RAT_MAX"
        if not self._rate_settled:
            return "waiting for the pose rate"
        return None

    # -- control: the one paced tick --------------------------------------------------------

    def _limits(self) -> Limits:
        speed, wp_speed = self.config.speed_max, self.vehicle.wp_speed
        if wp_speed is not None and wp_speed > 0.0:
            speed = min(speed, wp_speed) if speed > 0.0 else wp_speed
        yaw_rate, turn_rate = self.config.yaw_rate_max, self.vehicle.turn_rate_max
        if yaw_rate <= 0.0:
            yaw_rate = (
                math.radians(turn_rate) if turn_rate is not None and turn_rate > 0.0 else DEFAULT_YAW_RATE_MAX
            )
        return Limits(speed, yaw_rate)

    def _tick(self, now: float, tick: Tick) -> None:
        c = self.config
        self.poses.consume()
        self._result.ticks += 1
        latest = self.poses.latest
        limits = self._limits()
        cause = self._pose_fault(latest, limits)
        if cause is None:
            cause = self._rules.stop_cause(now, self.vehicle, latest.arrival if latest else None)
        if cause is None and not self._result.engaged:
            cause = self._not_ready(now)
        decision = decide(cause, self._result.engaged)
        sample: ReferenceSample | None = None
        output: TrackerOutput | None = None
        setpoint: Setpoint | None = None
        pose: Pose | None = None
        lead = 0.0
        if decision.action is Action.TRACK:
            assert latest is not None  # no cause: there is a fresh enough pose
            if self._reference is None:
                self._engage(latest.pose, latest.arrival, now)
            elif not self.reference_clock.tracking:
                log.info("resuming at reference time %.3f s", self.reference_clock.time)
            # what the law sees: the pose (predicted to when the setpoint acts, with a vehicle
            # file) and the reference at the same instant, ``lead`` s after the measured pose's
            law_input = self.compensator.law_input(latest.pose, latest.arrival, now)
            pose, lead = law_input.pose, law_input.lead
            sample = self._reference_sample(latest.arrival, lead)
            output = self.law(sample, pose)
            setpoint, fault = self._command(now, output, limits, sample)
            if fault is not None:
                self._fail(fault)
                decision = Decision(Action.STOP, fault)
            else:
                assert setpoint is not None
                self._send_setpoint(setpoint)
                if tick.pose_triggered:
                    self._result.latencies.append(time.monotonic() - latest.arrival)
                self.status.v, self.status.omega = setpoint.v, -setpoint.yaw_rate
                if c.duration > 0.0 and self.reference_clock.time >= c.duration:
                    self._stop_reason = self._stop_reason or f"tracked {c.duration:g} s"
            self.status.x_e, self.status.y_e, self.status.theta_e = output.x_e, output.y_e, output.theta_e
        if decision.action is Action.STOP:
            self.reference_clock.hold()
            self._faults.paused()
            setpoint = ZERO
            self._send_setpoint(ZERO)
            self.compensator.stopped(now)
            self.status.v = self.status.omega = 0.0
        self._set_state(decision.state)
        self.status.pose_rate = self.poses.rate(now)
        self._log.write(
            now, self._state, latest.pose if latest else None, self.poses.age(now),
            self._sample_time, sample, output, setpoint, pose, lead,
        )  # fmt: skip

    def _pose_fault(self, latest: StampedPose | None, limits: Limits) -> str | None:
        """The fault of a pose not checked before (a non-finite or impossible one): the run ends."""
        if latest is None or latest is self._checked:
            return None
        self._checked = latest
        fault = self._faults.pose(latest, limits.speed_max)
        if fault is not None:
            self._fail(fault)
        return fault

    def _command(
        self, now: float, output: TrackerOutput, limits: Limits, reference: ReferenceSample
    ) -> tuple[Setpoint | None, str | None]:
        """The setpoint of the law's output within the limits, or the fault that forbids it.

        With a vehicle file the command is then mapped to what the vehicle delivers, and
        bounded by the limits again (the mapping may ask more than the law did).
        """
        fault = self._faults.output(output)
        if fault is not None:
            return None, fault
        v, omega, limited = body_setpoint(output, self.vehicle_geometry, limits)
        fault = self._faults.tracking(now, output, limited or bool(output.saturated))
        if fault is not None:
            return None, fault
        if self.compensator.active:
            v, omega = self.compensator.command(v, omega, now, reference, limits.yaw_rate_max)
            if limits.speed_max > 0.0:
                v = min(max(v, -limits.speed_max), limits.speed_max)
        return Setpoint(v, yaw_rate_from_omega(omega)), None

    def _reference_sample(self, pose_time: float, lead: float = 0.0) -> ReferenceSample:
        """The reference ``lead`` s after the one of a pose that arrived at ``pose_time`` (monotonic s)."""
        assert self._reference is not None
        self._sample_time = self.reference_clock.track(pose_time) + lead
        return self._reference.sample(self._sample_time)

    def _engage(self, pose: Pose, pose_time: float, now: float) -> None:
        reference = self.plan.reference()
        if not self.config.absolute:
            reference = place_reference(reference, self.plan.start_pose, pose, 0.0)
        self._reference = reference
        self._result.engaged = True
        self.clock.align(pose_time, now)  # poses land mid-slot
        self.compensator.start(now)
        log.info(
            "engaged at x=%.3f m, y=%.3f m, theta=%.3f rad (%s)",
            pose.x, pose.y, pose.theta, "absolute" if self.config.absolute else "relative",
        )  # fmt: skip

    def _set_state(self, state: str) -> None:
        if state != self._state:
            stopped = state.startswith("stopped")
            log.log(
                logging.WARNING if stopped else logging.INFO,
                "%s",
                f"zero setpoints: {state}" if stopped else state,
            )
            self._state = state
        self.status.state = state

    # -- sending ----------------------------------------------------------------------

    def _send_setpoint(self, setpoint: Setpoint) -> None:
        target = self.vehicle.system
        if target is None:
            return
        self.link.send(setpoint.message(int((time.monotonic() - self._start) * 1000.0), target))
        self._result.setpoints += 1
        if setpoint.is_zero:
            self._result.zero_setpoints += 1

    def _send_heartbeat(self) -> None:
        self.link.send(
            self.link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
            )
        )

    def _final_stop(self, reason: str) -> None:
        """Zero setpoints (FINAL_STOP_SETPOINTS, one period apart) if the vehicle was ever commanded,
        then the vehicle left as ``on_exit`` says."""
        self._result.reason = reason
        limits = self._limits()
        self._result.speed_max, self._result.yaw_rate_max = limits.speed_max, limits.yaw_rate_max
        self._result.control_rate = self.clock.rate
        try:
            if self._result.engaged:
                log.warning("stopping: %s", reason)
                for i in range(FINAL_STOP_SETPOINTS):
                    if i:
                        time.sleep(self.clock.period)
                    self._send_setpoint(ZERO)
            left = self._leave_vehicle()
        except OSError as error:  # the link itself may be what failed
            log.error("could not send the stop: %s", error)
            left = None
        vehicle = self.vehicle
        self._result.left_in = (
            left or f"{mode_name(vehicle.mode)}, {'armed' if vehicle.armed else 'disarmed'}"
        )
        self._result.counters = self.link.counters.as_dict()
        self.status.mode, self.status.armed = mode_name(vehicle.mode), vehicle.armed
        if not self._result.engaged:
            self._set_state(f"finished: {reason}")
            return
        self.reference_clock.hold()
        self.status.v = self.status.omega = 0.0
        self.status.state = self._state = f"stopped: {reason}"
        latest = self.poses.latest
        now = time.monotonic()
        self._log.write(now, self._state, latest.pose if latest else None, self.poses.age(now), setpoint=ZERO)

    def _leave_vehicle(self) -> str | None:
        """Undo the gateway's own mode change or arming (``on_exit``); what it was left in, if it asked."""
        command = self.vehicle.exit_command(self.config.on_exit)
        if command is None:
            return None
        wanted, message = command
        log.info("leaving the vehicle %s (--on-exit %s)", wanted, self.config.on_exit.value)
        deadline = time.monotonic() + _EXIT_WAIT
        sent = -math.inf
        while not self.vehicle.exit_done(wanted, message.command):
            now = time.monotonic()
            if now >= deadline or self.link.peer_gone:
                log.warning("the vehicle did not confirm %s", wanted)
                return None
            if now - sent >= _EXIT_RETRY:
                self.link.send(message)
                sent = now
            if self.link.wait(min(deadline, sent + _EXIT_RETRY) - now):
                for item in self.link.receive():
                    self._handle(item)
        log.info("vehicle left %s", wanted)
        return wanted
