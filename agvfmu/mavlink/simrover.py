"""A MAVLink endpoint that behaves like ArduPilot Rover in GUIDED mode (as measured on Rover's own simulator).

For tests, demos and users without a vehicle. The vehicle is the core's
:class:`~agvfmu.core.RoverModel`: the speed and yaw-rate channels answer a setpoint each with
its own dead time, lag and limits (:data:`SKID_STEER`: ArduPilot Rover SITL's measured
skid-steer model; :data:`ACKERMANN`: the car-like default frame, which cannot turn in place and
delivers only part of the yaw rate at low speed), the yaw rate capped at ATC_STR_RAT_MAX. Poses
go out in NED through :mod:`.frames`, the same module the gateway converts them back with,
``pose_delay`` after they are measured (stamped with the measurement's ``time_boot_ms``), with
optional seeded Gaussian noise; TIMESYNC is answered, so a client can measure that delay.

What it does as ArduPilot does: HEARTBEAT at 1 Hz (ground rover, ArduPilot, custom modes);
arming refused with a STATUSTEXT until "ready" (a configurable delay; no pose before that,
as there is no EKF origin); SET_MODE and MAV_CMD_DO_SET_MODE; MAV_CMD_SET_MESSAGE_INTERVAL
acknowledged, DENIED above a maximum rate, streams at 1 Hz by default; LOCAL_POSITION_NED
and ATTITUDE sent in the same tick with the same ``time_boot_ms``; PARAM_REQUEST_READ of
WP_SPEED and ATC_STR_RAT_MAX answered and the speed and turn rate capped at them; a refused
arm's reason sent as STATUSTEXT after its COMMAND_ACK; SET_POSITION_TARGET_LOCAL_NED acted on only
with an acceleration-ignore bit, in GUIDED and armed, never acknowledged; the 3 s setpoint
timeout with its STATUSTEXT and braking. The setpoint rules follow Rover's own handler in
``Rover/GCS_MAVLink_Rover.cpp`` and the timeout ``Rover/mode_guided.cpp``.
"""

from __future__ import annotations

import logging
import math
import random
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from ..core import Response, RoverModel, Vehicle
from .ardupilot import ACCEL_IGNORE, GUIDED, MANUAL, MODE_NAMES, mode_name
from .clock import WALL, Clock
from .frames import ned_from_pose, ned_velocity, omega_from_yaw_rate, pose_from_ned, yawspeed_from_omega
from .link import Link, mavlink
from .transport import Transport

_VEHICLE = Vehicle()  # the geometry every part of agvfmu defaults to

__all__ = [
    "SimRoverOptions",
    "SimRover",
    "SetpointRecord",
    "pose_speed",
    "MotionRecord",
    "SKID_STEER",
    "ACKERMANN",
    "FRAMES",
]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_STREAMED = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE)
_NOT_READY = "EKF3 waiting for GPS config data"

SKID_STEER = Response(
    speed_dead_time=0.04, speed_lag=0.17, accel_max=1.1, speed_trim_time=5.2,
    yaw_dead_time=0.02, yaw_accel_max=2.1,
)  # fmt: skip
"""ArduPilot Rover SITL's skid steer (``--model rover-skid``, ArduRover 4.7.0-dev) as identify's fit
measured it (``agvfmu.tools.bench.sitl``), its speed against the reported speed: the setpoint
rate-limited at ATC_ACCEL_MAX (1 m/s^2; 1.1 fitted), the speed 0.04 s later and 0.17 s behind that ramp,
ATC_SPEED_I's trim (5-8 % overshoot after a step from rest, settled at the speed asked over about 5
s); the yaw rate answers within about 0.02 s and ramps at ATC_STR_ACC_MAX (120 deg/s^2, 2.1 rad/s^2)
to the rate asked (no lag behind the ramp fitted). Before the channels limited their setpoint (a limit on
the channel's own rate), the same steps fitted 0.16 s of dead time and a 0.16 s lag, which delayed
every smooth change by 0.32 s where SITL takes about 0.2 s. What the double does not do as SITL
does: its reported speed and yaw rate are the pose's own (SITL's EKF velocity lags the pose by 0.02
s, and the pose moves 1-3 cm/s faster or slower than it reports, along the heading, with the same
sign at opposite headings; its gyro yaw rate lags by 0.06 s), and its heading has no estimator error
(SITL's EKF yaw steps by about 2 degrees when the vehicle starts to move and takes minutes to
settle)."""

ACKERMANN = Response(
    speed_dead_time=0.18, speed_lag=0.49, accel_max=1.66, speed_trim_time=1.15,
    yaw_dead_time=0.03, yaw_accel_max=2.1, yaw_full_speed=1.0, turn_radius_min=0.9,
)  # fmt: skip
"""ArduPilot Rover SITL's car (``--model rover``, its default frame), measured alike: no turning in
place; the yaw rate falls in proportion to the speed below 1 m/s (its steering rate controller's
I term is held at low speed, so FF + P deliver about the speed in m/s times the rate asked) and no
turn is tighter than 0.9 m (SITL's turning circle of 1.8 m); the speed answers slowly (0.18 s, then
a 0.49 s lag behind the setpoint's ramp) and overshoots by 15-30 % after a step (its cruise
throttle feeds 1.2 times the speed forward, ATC_SPEED_I trims it back over about 1 s). The
double's yaw delivery is linear in the speed up to 1 m/s; SITL's is not quite (1.08 times the
speed at 0.2 m/s, 0.91 at 1 m/s)."""

FRAMES = {"skid": SKID_STEER, "ackermann": ACKERMANN}
_SETPOINT_FRAMES = (
    mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
)  # fmt: skip
_POSITION_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)  # fmt: skip
_VELOCITY_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)  # fmt: skip


@dataclass(frozen=True)
class SimRoverOptions:
    """How the simulated rover behaves; the defaults are the magnitudes measured on Rover's own simulator.

    Attributes
    ----------
    ready_delay : float
        s from start until arming is allowed and poses are sent (ArduPilot: 30-40 s).
    max_message_rate : float
        Hz; a SET_MESSAGE_INTERVAL asking for more is DENIED (ArduPilot: 50 Hz is denied,
        40 Hz accepted).
    wp_speed : float
        WP_SPEED, m/s: the speed cap, answered to PARAM_REQUEST_READ (0: none; Rover then uses its
        CRUISE_SPEED, which is not simulated).
    setpoint_timeout : float
        s without a setpoint after which the rover brakes and says so.
    response : Response
        How the rover answers setpoints (dead times, lags, limits, gains, car-like steering)
        and how late its poses go out (``pose_delay``).
    turn_rate_max : float
        ATC_STR_RAT_MAX, deg/s: the turn-rate cap, answered to PARAM_REQUEST_READ (0 = none).
    noise_position_std, noise_heading_std, noise_speed_std, noise_yaw_rate_std : float
        Gaussian noise on the reported position (m), yaw (rad), velocity (m/s, each of vx, vy)
        and yaw speed (rad/s).
    noise_seed : int
    velocity_bias : float
        m/s: the velocity the rover reports is this much slower along its heading than its pose
        moves, and its speed loop closes on the reported one, so the pose moves this much faster
        than asked (ArduPilot's EKF on Rover SITL, issue 17: -1 to +2.5 cm/s at 0.5 m/s).
    physics_rate : float
        Hz of the simulation loop (streams are sent on its ticks).
    north, east, yaw : float
        Start pose in NED: m, m, rad (yaw clockwise from north).
    wheel_radius, track_width : float
        m.
    system_id, component_id : int
        The rover's MAVLink ids.
    stream_rate : float
        Hz of LOCAL_POSITION_NED and ATTITUDE before any SET_MESSAGE_INTERVAL (ArduPilot's SRn_
        defaults: about 1 Hz).
    mav_type, autopilot : int
        What its HEARTBEAT says it is (MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA); tests
        make it another vehicle this way.
    """

    ready_delay: float = 5.0
    max_message_rate: float = 40.0
    wp_speed: float = 2.0
    setpoint_timeout: float = 3.0
    response: Response = field(default=SKID_STEER)
    turn_rate_max: float = 120.0
    noise_position_std: float = 0.0
    noise_heading_std: float = 0.0
    noise_speed_std: float = 0.0
    noise_yaw_rate_std: float = 0.0
    noise_seed: int = 0
    velocity_bias: float = 0.0
    physics_rate: float = 100.0
    north: float = 0.0
    east: float = 0.0
    yaw: float = 0.0
    wheel_radius: float = _VEHICLE.wheel_radius
    track_width: float = _VEHICLE.track_width
    system_id: int = 1
    component_id: int = 1
    stream_rate: float = 1.0
    mav_type: int = mavlink.MAV_TYPE_GROUND_ROVER
    autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    def __post_init__(self) -> None:
        if not isinstance(self.response, Response):
            raise ValueError(f"SimRoverOptions.response must be a Response, got {self.response!r}")
        nonnegative = ("ready_delay", "wp_speed", "setpoint_timeout", "turn_rate_max", "noise_position_std")
        for name in (*nonnegative, "noise_heading_std", "noise_speed_std", "noise_yaw_rate_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SimRoverOptions.{name} must be >= 0, got {value!r}")
        if not (math.isfinite(self.velocity_bias) and abs(self.velocity_bias) <= 1.0):
            raise ValueError(
                f"SimRoverOptions.velocity_bias must be within +-1 m/s, got {self.velocity_bias!r}"
            )
        for name in ("max_message_rate", "physics_rate", "stream_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SimRoverOptions.{name} must be > 0, got {value!r}")


class SetpointRecord(NamedTuple):
    """A SET_POSITION_TARGET_LOCAL_NED as the rover received it (monotonic time, s; its MAV_FRAME)."""

    time: float
    vx: float
    yaw_rate: float
    type_mask: int
    acted_on: bool
    frame: int


class MotionRecord(NamedTuple):
    """The rover's true state at one physics tick: monotonic time, pose (tracker frame), speeds."""

    time: float
    x: float
    y: float
    theta: float
    v: float
    omega: float
    mode: int
    armed: bool


@dataclass
class _Stream:
    interval: float  # s; 0 = off
    last_slot: int = -1


@dataclass
class _Faults:
    """Test and demo switches: stop sending poses or heartbeats."""

    pose: bool = True
    heartbeat: bool = True


class SimRover:
    """The simulated ArduPilot Rover on a MAVLink link.

    Parameters
    ----------
    url : str
        Where to listen or send (``tcpin:127.0.0.1:5760``, ``udpout:127.0.0.1:14550``, ...).
    options : SimRoverOptions
    signing_key : bytes, optional
        With a key, outgoing messages are signed and (``require_signing``) unsigned or wrongly
        signed incoming ones ignored.
    transport : Transport, optional
        The transport to use instead of opening ``url`` (an in-memory one, :mod:`.simtime`).
    clock : Clock
        The rover's time: the wall clock (real time), or a :class:`~.simtime.SimClock`.

    Notes
    -----
    :meth:`run` owns the link; on the wall clock the other public methods may be called from
    other threads (on a SimClock, from the clock's callbacks).
    """

    def __init__(
        self,
        url: str,
        options: SimRoverOptions | None = None,
        signing_key: bytes | None = None,
        require_signing: bool = True,
        *,
        transport: Transport | None = None,
        clock: Clock = WALL,
    ) -> None:
        self.options = options or SimRoverOptions()
        o = self.options
        self.clock = clock
        self.link = Link(
            url, o.system_id, o.component_id, signing_key, require_signing, transport=transport, clock=clock
        )
        self.vehicle = Vehicle(o.wheel_radius, o.track_width)
        start = pose_from_ned(o.north, o.east, o.yaw)
        self.model = RoverModel(start.x, start.y, start.theta, o.response)
        self._rng = random.Random(o.noise_seed)
        # delayed poses: when each is due, the streams it goes out on, its time_boot_ms, and the
        # pose and velocity measured (x, y, theta, speed, yaw rate)
        self._outbox: deque[tuple[float, list[int], int, tuple[float, float, float, float, float]]] = deque()
        self.mode = MANUAL
        self.armed = False
        self.setpoints: list[SetpointRecord] = []
        self.motion: list[MotionRecord] = []
        self.statustexts: list[str] = []
        self._text_id = 0
        self.pose_sent: list[float] = []  # monotonic times of the pose messages sent
        self._target = (0.0, 0.0)  # v m/s, omega rad/s (CCW): the latest setpoint's
        self._acting = (0.0, 0.0)  # what this physics tick acts on: the target when it began
        self._last_setpoint: float | None = None
        self._timed_out = False
        self._streams = {msg_id: _Stream(1.0 / o.stream_rate) for msg_id in _STREAMED}
        self._faults = _Faults()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._boot = clock.monotonic()

    # -- controls for tests and demos (thread-safe) ---------------------------------------

    def stop(self) -> None:
        """Make :meth:`run` return at its next tick."""
        self._stop.set()

    def set_mode(self, mode: int) -> None:
        """Switch mode as the vehicle itself (a pilot, a failsafe) would."""
        with self._lock:
            self._apply_mode(mode)

    def send_poses(self, on: bool) -> None:
        """Stop (False) or resume (True) sending LOCAL_POSITION_NED and ATTITUDE."""
        self._faults.pose = on

    def send_heartbeats(self, on: bool) -> None:
        """Stop (False) or resume (True) sending HEARTBEAT."""
        self._faults.heartbeat = on

    @property
    def ready(self) -> bool:
        return self.clock.monotonic() - self._boot >= self.options.ready_delay

    @property
    def state(self) -> tuple[int, bool]:
        """(mode, armed)."""
        return self.mode, self.armed

    # -- the loop -------------------------------------------------------------------------

    def run(self, duration: float | None = None) -> None:
        """Simulate (in the clock's time) until :meth:`stop` or for ``duration`` s; closes the link."""
        h = 1.0 / self.options.physics_rate
        start = self.clock.monotonic()
        k = 0
        try:
            while not self._stop.is_set():
                t = start + k * h
                if duration is not None and t - start >= duration:
                    break
                self._receive_until(t + h)
                with self._lock:
                    self._tick(t, h, k)
                k += 1
                behind = int((self.clock.monotonic() - start) / h) - k
                if behind > 10:  # a stall (debugger, overloaded host): skip, do not race
                    log.warning("simrover fell %d ticks behind; skipping them", behind)
                    k += behind
        finally:
            self.link.close()

    def _receive_until(self, deadline: float) -> None:
        while True:
            remaining = deadline - self.clock.monotonic()
            if remaining <= 0.0:
                return
            if not self.link.wait(remaining):
                continue
            received = self.link.receive()
            with self._lock:
                for item in received:
                    self._handle(item.message)
            if self.link.peer_gone:  # nothing more will come: wait out the tick
                self.clock.sleep(deadline - self.clock.monotonic())
                return

    def _tick(self, t: float, h: float, k: int) -> None:
        o = self.options
        if self.mode == GUIDED and self.armed and self._last_setpoint is not None:
            if not self._timed_out and t - self._last_setpoint > o.setpoint_timeout:
                self._timed_out = True
                self._target = self._acting = (0.0, 0.0)
                self._statustext(mavlink.MAV_SEVERITY_WARNING, "target not received last 3secs, stopping")
        # a setpoint that arrived during this tick acts from the next one, as in Rover's loop
        driven = self.mode == GUIDED and self.armed
        v, omega = self._acting if driven else (0.0, 0.0)
        v = pose_speed(v, o.velocity_bias)
        if not driven:
            self.model.release()  # HOLD / disarmed: throttle 0, the speed integrator reset (no reverse)
        self.model.step(t - self._boot, h, v, omega)
        self._acting = self._target
        x, y, theta = self.model.pose
        speed, yaw_rate = self.model.velocity
        self.motion.append(MotionRecord(t + h, x, y, theta, speed, yaw_rate, self.mode, self.armed))
        now_s = t + h - self._boot
        if self._faults.heartbeat and (k == 0 or _slot(now_s, 1.0) != _slot(now_s - h, 1.0)):
            self._heartbeat()
        if self._faults.pose and self.ready:
            due = []
            for msg_id, stream in self._streams.items():
                if stream.interval > 0 and _slot(now_s, stream.interval) > stream.last_slot:
                    stream.last_slot = _slot(now_s, stream.interval)
                    due.append(msg_id)
            if due:
                g = self._rng.gauss
                measured = (
                    x + g(0.0, o.noise_position_std) if o.noise_position_std else x,
                    y + g(0.0, o.noise_position_std) if o.noise_position_std else y,
                    theta + g(0.0, o.noise_heading_std) if o.noise_heading_std else theta,
                    speed - o.velocity_bias, yaw_rate,
                )  # fmt: skip
                self._outbox.append((now_s + o.response.pose_delay, due, int(now_s * 1000.0), measured))
        while self._outbox and self._outbox[0][0] <= now_s + 1e-9:
            _, due, time_boot_ms, measured = self._outbox.popleft()
            self._send_pose(due, time_boot_ms, *measured)

    # -- outgoing ---------------------------------------------------------------------

    def _heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        self.link.send(
            self.link.mav.heartbeat_encode(
                self.options.mav_type, self.options.autopilot, base, self.mode, status
            )
        )

    def _send_pose(
        self, due: list[int], time_boot_ms: int, x: float, y: float, theta: float, v: float, omega: float
    ) -> None:
        ned = ned_from_pose(x, y, theta)
        mav = self.link.mav
        self.pose_sent.append(self.clock.monotonic())
        o, g = self.options, self._rng.gauss
        if mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED in due:
            vn, ve = ned_velocity(v, theta)
            if o.noise_speed_std:
                vn, ve = vn + g(0.0, o.noise_speed_std), ve + g(0.0, o.noise_speed_std)
            self.link.send(mav.local_position_ned_encode(time_boot_ms, ned.north, ned.east, 0.0, vn, ve, 0.0))
        if mavlink.MAVLINK_MSG_ID_ATTITUDE in due:
            yawspeed = yawspeed_from_omega(omega) + (
                g(0.0, o.noise_yaw_rate_std) if o.noise_yaw_rate_std else 0.0
            )
            self.link.send(mav.attitude_encode(time_boot_ms, 0.0, 0.0, ned.yaw, 0.0, 0.0, yawspeed))

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        log.info("simrover: %s", text)
        data = text.encode("ascii", errors="replace")
        if len(data) <= 50:
            self.link.send(self.link.mav.statustext_encode(severity, data))
            return
        self._text_id = self._text_id % 65535 + 1  # long texts go in 50-byte chunks, as ArduPilot's
        for seq, start in enumerate(range(0, len(data), 50)):
            self.link.send(
                self.link.mav.statustext_encode(severity, data[start : start + 50], self._text_id, seq)
            )

    def _ack(self, command: int, result: int, msg: Any) -> None:
        self.link.send(
            self.link.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    # -- incoming ---------------------------------------------------------------------

    def _for_me(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.options.system_id)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and self._for_me(msg):
            self._setpoint(msg)
        elif kind == "COMMAND_LONG" and self._for_me(msg):
            self._command(msg)
        elif kind == "SET_MODE" and self._for_me(msg):
            if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and msg.custom_mode in MODE_NAMES:
                self._apply_mode(msg.custom_mode)
                self._ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, msg)
            else:
                self._ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_FAILED, msg)
        elif kind == "PARAM_REQUEST_READ" and self._for_me(msg):
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            params = {"WP_SPEED": self.options.wp_speed, "ATC_STR_RAT_MAX": self.options.turn_rate_max}
            if name in params:
                index = list(params).index(name)
                self.link.send(
                    self.link.mav.param_value_encode(
                        name.encode(), params[name], mavlink.MAV_PARAM_TYPE_REAL32, len(params), index
                    )
                )
        elif kind == "TIMESYNC" and msg.tc1 == 0:  # as ArduPilot's GCS_MAVLINK::handle_timesync
            now_ns = int((self.clock.monotonic() - self._boot) * 1e9)
            self.link.send(self.link.mav.timesync_encode(now_ns, msg.ts1))

    def _apply_mode(self, mode: int) -> None:
        if mode != self.mode:
            log.info("simrover: mode %s -> %s", mode_name(self.mode), mode_name(mode))
        self.mode = mode
        if mode != GUIDED:
            self._target = (0.0, 0.0)
            self._last_setpoint = None

    def _command(self, msg: Any) -> None:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), msg.param2
            if msg_id not in self._streams:
                self._ack(cmd, mavlink.MAV_RESULT_DENIED, msg)
            elif interval_us < 0:
                self._set_interval(msg_id, 0.0)
                self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, msg)
            elif interval_us == 0:
                self._set_interval(msg_id, 1.0)
                self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, msg)
            elif 1e6 / interval_us > self.options.max_message_rate * (1.0 + 1e-9):
                self._ack(cmd, mavlink.MAV_RESULT_DENIED, msg)
            else:
                self._set_interval(msg_id, interval_us * 1e-6)
                self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, msg)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            mode = int(msg.param2)
            if int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode in MODE_NAMES:
                self._apply_mode(mode)
                self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, msg)
            else:
                self._ack(cmd, mavlink.MAV_RESULT_FAILED, msg)
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                if not self.ready:  # ArduPilot acknowledges first, then says why
                    self._ack(cmd, mavlink.MAV_RESULT_FAILED, msg)
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: {_NOT_READY}")
                    return
                self.armed = True
                self._statustext(mavlink.MAV_SEVERITY_INFO, "Throttle armed")
            else:
                self.armed = False
                self._target = (0.0, 0.0)
                self._statustext(mavlink.MAV_SEVERITY_INFO, "Throttle disarmed")
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, msg)
        else:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED, msg)

    def _set_interval(self, msg_id: int, interval: float) -> None:
        """A stream's new interval (s; 0 = off), counted from now: its slots are the new interval's."""
        stream = self._streams[msg_id]
        stream.interval = interval
        stream.last_slot = _slot(self.clock.monotonic() - self._boot, interval) if interval > 0 else -1

    def _setpoint(self, msg: Any) -> None:
        """SET_POSITION_TARGET_LOCAL_NED as Rover's handler treats it (GCS_MAVLink_Rover.cpp).

        Outside GUIDED, or in a frame other than LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED and
        BODY_OFFSET_NED, it is silently ignored; without an acceleration-ignore bit it is
        dropped with a STATUSTEXT. Of the target kinds, turn rate and speed (velocity + yaw
        rate) and turn rate alone are simulated; speed is the velocity's length, signed by vx
        and capped at WP_SPEED. Nothing is acknowledged. Disarmed, nothing moves.
        """
        now = self.clock.monotonic()
        mask = msg.type_mask
        usable = self.mode == GUIDED and msg.coordinate_frame in _SETPOINT_FRAMES
        if usable and not mask & ACCEL_IGNORE:
            self._statustext(
                mavlink.MAV_SEVERITY_INFO, "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask"
            )
            usable = False
        velocity = not mask & _VELOCITY_IGNORE
        yaw_rate = not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        heading = not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        position = not mask & _POSITION_IGNORE
        usable = usable and yaw_rate and not heading and not position
        acted = usable and self.armed
        self.setpoints.append(SetpointRecord(now, msg.vx, msg.yaw_rate, mask, acted, msg.coordinate_frame))
        if acted:
            speed = (
                math.copysign(min(math.hypot(msg.vx, msg.vy), self.options.wp_speed or math.inf), msg.vx)
                if velocity
                else 0.0
            )
            omega = omega_from_yaw_rate(msg.yaw_rate)
            cap = math.radians(self.options.turn_rate_max)
            if cap > 0.0:
                omega = min(max(omega, -cap), cap)
            self._target = (speed, omega)
            self._last_setpoint = now
            self._timed_out = False


def pose_speed(asked: float, velocity_bias: float) -> float:
    """m/s the pose moves at for ``asked`` of a speed loop closing on a velocity reported
    ``velocity_bias`` slower than the pose moves (along the heading; 0 is a stop, no bias)."""
    return asked + velocity_bias if asked != 0.0 else 0.0


def _slot(t: float, interval: float) -> int:
    """Index of the interval-long slot t falls in (streams and heartbeat are counted on it)."""
    return math.floor(t / interval + 1e-9)
