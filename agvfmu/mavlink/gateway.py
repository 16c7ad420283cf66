"""The MAVLink gateway: the backstepping law drives an ArduPilot Rover in GUIDED mode.

The gateway is the control loop over a :class:`~.session.VehicleSession` (the link, the vehicle's
identity and limits, its poses in order, the stream rates, its clock, and the one policy for
whether it may move), in one loop: input is handled in one place (the session), and setpoints go
out from one paced control tick, :meth:`Gateway._tick`::

    VehicleSession.pump --> poses, mode, limits, rates, faults
    ControlClock.take(now, fresh pose) --Tick--> _tick:
        VehicleSession.motion_cause -> decide -> track: ReferenceClock -> law -> CommandPipeline
                                                 stop:  ZERO setpoint
        --> VehicleSession.send;  the row --> FlightLog
    periodic: VehicleSession.service (our HEARTBEAT, WP_SPEED / ATC_STR_RAT_MAX, GUIDED, arming,
              SET_MESSAGE_INTERVAL, TIMESYNC)

Safety (:mod:`.session`, :mod:`.safety`): once engaged, every tick whose pose is stale, whose
vehicle heartbeat is lost, whose vehicle is not in GUIDED or not armed sends an explicit zero
setpoint and says why; so do SIGINT/SIGTERM (through :meth:`Gateway.request_stop`), the end of
the run and any exception. When the cause clears, tracking resumes with the reference's clock
re-anchored where it stopped, so it does not jump (:mod:`.clock`). A fault (a non-finite or
impossible pose, a non-finite law output, a diverging loop, commands pinned at their limits)
ends the run: zero setpoints, and :attr:`GatewayResult.fault` says which.

Nothing moves the vehicle before the session knows it is an ArduPilot Rover and knows its limits
(given, or its own WP_SPEED and ATC_STR_RAT_MAX, finite and > 0): a vehicle that is not a rover,
or whose limits are unknown or 0, is refused with the reason before any mode change, arming or
setpoint. When it ends, the gateway leaves the vehicle stopped and, by default, undoes its own
mode change or arming (``on_exit``, :class:`~.vehicle.OnExit`). Time is the link's clock: the
wall clock on a real link, a :class:`~.simtime.SimClock` in simulated time.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..core import ReferenceSample, Response, TrackerOutput
from ..core.trajectory import Reference
from .ardupilot import Setpoint, mode_name
from .clock import ControlClock, ReferenceClock, Tick
from .compensate import check_turns
from .control import Law
from .flightlog import LOG_COLUMNS, FlightLog
from .frames import Pose
from .link import Link, mavlink
from .pipeline import CommandPipeline
from .plan import TrackingPlan, place_reference
from .safety import FINAL_STOP_SETPOINTS, ZERO, Action, Decision, FaultLimits, FaultWatch, decide
from .session import SessionConfig, VehicleSession
from .vehicle import GatewayError, OnExit, VehicleTracker

__all__ = [
    "GatewayConfig", "GatewayError", "GatewayResult", "GatewayStatus", "Gateway", "LOG_COLUMNS", "OnExit",
]  # fmt: skip

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_LINK_DELAY_FLOOR = 0.01
"""s: a link adding less than this to the vehicle file's pose delay is the file's own link."""


@dataclass(frozen=True)
class GatewayConfig:
    """How the gateway runs; times in s, rates in Hz, limits in m/s and rad/s.

    Attributes
    ----------
    rate : float
        Control rate: one setpoint per slot of 1/rate s (lowered to the pose rate the vehicle
        grants, or to the one measured when it answers no rate request).
    pose_rate : float
        Rate asked for LOCAL_POSITION_NED and ATTITUDE (0 = the control rate); lower rates are
        tried when the vehicle DENIES it.
    duration : float
        Reference time to track before stopping and exiting (0 = until stopped).
    arm : bool
        Set GUIDED and arm the vehicle (retrying while it refuses); otherwise wait for a person.
    allow_boat : bool
        Also drive an ArduPilot Rover that says it is a boat.
    absolute : bool
        Take the reference as given in local NED coordinates instead of relative to the vehicle.
    pose_stale, heartbeat_timeout : float
        Stop when the pose is older (by its arrival or by the vehicle's clock), or the vehicle's
        heartbeat is older, than this.
    connect_timeout, arm_timeout : float
        Give up when no vehicle heartbeat comes, or the vehicle has not armed, within this.
    speed_max, yaw_rate_max : float
        Limits on the setpoint, m/s and rad/s (one factor for both, so the curvature is kept).
        0 takes the vehicle's WP_SPEED, ATC_STR_RAT_MAX; a limit above the vehicle's is lowered
        to it. A limit that ends up unknown, not finite or 0 is refused before moving.
    max_error, pinned_time : float
        The faults that end the run (:class:`~.safety.FaultLimits`): m of position error, and s
        at the limits.
    on_exit : OnExit
        What to leave the vehicle in at the end (default: HOLD if the gateway switched it to
        GUIDED or armed it).
    response : Response or None
        The vehicle's measured response (a vehicle file from ``agvfmu identify``): the law's
        command is mapped to what the vehicle delivers (:mod:`.pipeline`), and a trajectory
        tighter than its turning radius is refused. None: nothing is known of it.
    predict : bool
        Feed the law the pose predicted to the instant the setpoint acts (needs ``response``).
    speed_bias : bool
        With ``response``: ask the speed less the live bias of the speed the vehicle reports against
        its pose's own (:class:`~agvfmu.core.response.SpeedBias`: Rover's speed loop closes on the
        reported one).
    target_system : int
        The vehicle's system id (0: the first autopilot heard).
    system_id, component_id : int
        The gateway's own MAVLink ids (default: system 1, onboard computer).
    """

    rate: float = 25.0
    pose_rate: float = 0.0
    duration: float = 0.0
    arm: bool = False
    allow_boat: bool = False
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
    speed_bias: bool = True
    target_system: int = 0
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        for name in ("rate", "max_error", "pinned_time"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name in ("pose_rate", "duration"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        self.session()  # the session's own checks (timeouts, limits, ids)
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

    def session(self) -> SessionConfig:
        """The vehicle session's part of this configuration."""
        return SessionConfig(
            arm=self.arm, allow_boat=self.allow_boat, speed_max=self.speed_max,
            yaw_rate_max=self.yaw_rate_max,
            pose_rate=self.pose_rate or self.rate, pose_stale=self.pose_stale,
            heartbeat_timeout=self.heartbeat_timeout, connect_timeout=self.connect_timeout,
            arm_timeout=self.arm_timeout, target_system=self.target_system, system_id=self.system_id,
            component_id=self.component_id,
        )  # fmt: skip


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
    """Hz, the control rate used (the configured one, lowered to the granted or measured pose rate)."""
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0
    """The limits in force at the end, m/s and rad/s (0 if they never became known)."""
    left_in: str = ""
    """What the vehicle was left in: its mode and armed state as last heard (``"HOLD, armed"``)."""
    latencies: list[float] = field(default_factory=list, repr=False)
    """Pose arrival to setpoint sent, s, for each pose-triggered tracking tick."""
    counters: dict[str, int] = field(default_factory=dict)
    foreign: int = 0
    """Messages from systems other than the vehicle's, ignored."""
    early: int = 0
    """Messages that came before the vehicle's first HEARTBEAT, ignored."""
    other_components: int = 0
    """Messages from other components of the vehicle's system, ignored."""
    old_poses: int = 0
    """Pose halves older than the newest pose, ignored."""


class Gateway:
    """Drive a MAVLink vehicle along a plan with a law.

    Parameters
    ----------
    link : Link
        Open MAVLink link to the vehicle (owned by the caller); its clock is the gateway's.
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
        check_turns(plan.reference(), c.response)
        self.session = VehicleSession(link, c.session())
        self.clock = link.clock
        self.log_path = log_path
        self.status = GatewayStatus()
        self.pipeline = CommandPipeline(plan.scenario.tracker_vehicle(), c.response, c.predict, c.speed_bias)
        self.control = ControlClock(c.rate)
        self.reference_clock = ReferenceClock()
        self._stop_reason: str | None = None
        self._result = GatewayResult(reason="")
        self._faults = FaultWatch(c.fault_limits)
        self._rate_settled = False
        self._reference: Reference | None = None
        self._state = "connecting"
        self._log = FlightLog(log_path)
        self._sample_time = 0.0  # the reference time of the latest sample the law was given, s

    @property
    def vehicle(self) -> VehicleTracker:
        """The session's vehicle tracker (identity, mode, armed, texts, parameters)."""
        return self.session.vehicle

    # -- public -------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop (a signal handler may call this): it sends a stop and returns."""
        self._stop_reason = reason

    def run(self) -> GatewayResult:
        """Run until the duration is tracked, :meth:`request_stop`, or an error; always stops."""
        session = self.session
        start = session.start()
        self.control.start(start)
        with self._log:
            try:
                while self._stop_reason is None:
                    now = self.clock.monotonic()
                    session.service(now, prepare=not self._result.engaged)
                    self._settle_rate(now)
                    wake = min(self.control.deadline(session.poses.fresh is not None), session.next_service())
                    session.pump(wake)
                    if self._stop_reason is not None:
                        break  # asked to stop meanwhile (a signal): no further tracking tick
                    now = self.clock.monotonic()
                    fresh = session.poses.fresh
                    tick = self.control.take(now, fresh.arrival if fresh is not None else None)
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

    # -- periodic work --------------------------------------------------------------------

    def _settle_rate(self, now: float) -> None:
        """Once the pose rate is known, a control rate above it is lowered to it (and said)."""
        if self._rate_settled:
            return
        rate = self.session.pose_rate(now)
        if rate is None:
            return
        self._rate_settled = True
        self._result.pose_rate = self.session.streams.accepted_rate
        how = "granted" if self._result.pose_rate is not None else "measured (no rate request was answered)"
        if rate < self.control.rate * (1.0 - 1e-6):
            log.warning(
                "control rate lowered from %g Hz to %.3g Hz, the pose rate %s", self.control.rate, rate, how
            )
            self.control = ControlClock(rate)
            self.control.start(now)
        self._result.control_rate = self.control.rate

    # -- control: the one paced tick --------------------------------------------------------

    def _tick(self, now: float, tick: Tick) -> None:
        session = self.session
        session.poses.consume()
        self._result.ticks += 1
        latest = session.poses.latest
        cause = session.motion_cause(now)
        if session.fault is not None:
            self._fail(session.fault)
        decision = decide(cause, self._result.engaged)
        sample: ReferenceSample | None = None
        output: TrackerOutput | None = None
        setpoint: Setpoint | None = None
        pose: Pose | None = None
        pose_reference: ReferenceSample | None = None
        lead = 0.0
        if decision.action is Action.TRACK:
            assert latest is not None and session.limits is not None  # no cause: all known and fresh
            if self._reference is None:
                self._engage(latest.pose, latest.arrival, now)
            elif not self.reference_clock.tracking:
                log.info("resuming at reference time %.3f s", self.reference_clock.time)
            if math.isfinite(latest.v):  # the reported speed against the pose's (the speed bias)
                self.pipeline.observe(latest.stamp_ms * 1e-3, latest.pose, latest.v)
            # what the law sees: the pose (predicted to when the setpoint acts, with a vehicle
            # file) and the reference at the same instant, ``lead`` s after the measured pose's
            law_input = self.pipeline.law_input(latest.pose, latest.arrival, now)
            pose, lead = law_input.pose, law_input.lead
            sample = self._reference_sample(latest.arrival, lead)
            # the log's lead runs from the measured pose's own instant (its arrival less the pose
            # delay) to the instant the law's pose and reference stand for; the log pairs the
            # measured pose with the reference there too
            lead += self.pipeline.compensator.pose_delay
            if lead != 0.0:
                assert self._reference is not None  # engaged above
                pose_reference = self._reference.sample(self._sample_time - lead)
            output = self.law(sample, pose)
            setpoint, fault = self._command(now, output, sample)
            if fault is not None:
                self._fail(fault)
                decision = Decision(Action.STOP, fault)
            else:
                assert setpoint is not None
                session.send(setpoint)
                if tick.pose_triggered:
                    self._result.latencies.append(self.clock.monotonic() - latest.arrival)
                self.status.v, self.status.omega = setpoint.v, -setpoint.yaw_rate
                if self.config.duration > 0.0 and self.reference_clock.time >= self.config.duration:
                    self._stop_reason = self._stop_reason or f"tracked {self.config.duration:g} s"
            self.status.x_e, self.status.y_e, self.status.theta_e = output.x_e, output.y_e, output.theta_e
        if decision.action is Action.STOP:
            self.reference_clock.hold()
            self._faults.paused()
            setpoint = ZERO
            session.send(ZERO)
            self.pipeline.stopped(now)
            self.status.v = self.status.omega = 0.0
        self._set_state(decision.state)
        self._update_status(now)
        self._log.write(
            now, self._state, latest.pose if latest else None, session.poses.age(now),
            self._sample_time, sample, output, setpoint, pose, lead, pose_reference,
        )  # fmt: skip

    def _command(
        self, now: float, output: TrackerOutput, reference: ReferenceSample
    ) -> tuple[Setpoint | None, str | None]:
        """The setpoint of the law's output (the command pipeline), or the fault forbidding it."""
        fault = self._faults.output(output)
        if fault is not None:
            return None, fault
        limits = self.session.limits
        assert limits is not None
        pipeline = self.pipeline
        try:
            law = pipeline.limit(output, limits)
            fault = self._faults.tracking(now, output, law.pinned)
            if fault is not None:
                return None, fault
            command = pipeline.send(now, law, reference, limits)
        except ValueError as error:
            return None, f"command not finite: {error}"
        return command.setpoint, None

    def _reference_sample(self, pose_time: float, lead: float = 0.0) -> ReferenceSample:
        """The reference ``lead`` s after the one of a pose that arrived at ``pose_time`` (s)."""
        assert self._reference is not None
        self._sample_time = self.reference_clock.track(pose_time) + lead
        return self._reference.sample(self._sample_time)

    def _link_delay(self) -> float:
        """s the link adds each way to the delays the vehicle file was identified over (0 when not
        measured, without prediction, or under 10 ms: the file's own link), said in one line."""
        compensator = self.pipeline.compensator
        delay = self.session.link_delay()
        if not compensator.predict or compensator.response is None or delay is None:
            return 0.0
        extra = delay - compensator.response.pose_delay
        if extra < _LINK_DELAY_FLOOR:
            return 0.0
        log.info(
            "the link delivers poses %.0f ms later than the vehicle file's %.0f ms (TIMESYNC): "
            "predicting over %.0f ms more each way", 1e3 * delay, 1e3 * compensator.response.pose_delay,
            1e3 * extra,
        )  # fmt: skip
        return extra

    def _engage(self, pose: Pose, pose_time: float, now: float) -> None:
        reference = self.plan.reference()
        if not self.config.absolute:
            reference = place_reference(reference, self.plan.start_pose, pose, 0.0)
        self._reference = reference
        self._result.engaged = True
        self.control.align(pose_time, now)  # poses land mid-slot
        self.pipeline.start(now, self._link_delay())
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

    def _update_status(self, now: float) -> None:
        vehicle = self.session.vehicle
        self.status.mode, self.status.armed = mode_name(vehicle.mode), vehicle.armed
        self.status.statustext = vehicle.last_text
        self.status.pose_rate = self.session.poses.rate(now)

    # -- the end ----------------------------------------------------------------------------

    def _final_stop(self, reason: str) -> None:
        """Zero setpoints (FINAL_STOP_SETPOINTS, one period apart) if the vehicle was ever commanded,
        then the vehicle left as ``on_exit`` says."""
        session, result = self.session, self._result
        result.reason = reason
        limits = session.limits
        if limits is not None:
            result.speed_max, result.yaw_rate_max = limits.speed_max, limits.yaw_rate_max
        result.control_rate = self.control.rate
        try:
            if result.engaged:
                log.warning("stopping: %s", reason)
                session.stop(FINAL_STOP_SETPOINTS, self.control.period)
            left = session.leave(self.config.on_exit)
        except OSError as error:  # the link itself may be what failed
            log.error("could not send the stop: %s", error)
            left = None
        result.left_in = left or session.left_in()
        result.setpoints, result.zero_setpoints = session.setpoints, session.zero_setpoints
        result.counters = self.link.counters.as_dict()
        counters = session.counters
        result.foreign, result.early = counters.foreign, counters.early
        result.other_components, result.old_poses = counters.other_components, session.poses.old
        now = self.clock.monotonic()
        self._update_status(now)
        if not result.engaged:
            self._set_state(f"finished: {reason}")
            return
        self.reference_clock.hold()
        self.status.v = self.status.omega = 0.0
        self.status.state = self._state = f"stopped: {reason}"
        latest = session.poses.latest
        self._log.write(
            now, self._state, latest.pose if latest else None, session.poses.age(now), setpoint=ZERO
        )
