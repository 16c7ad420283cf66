"""The MAVLink gateway: the backstepping law drives an ArduPilot Rover in GUIDED mode.

One loop, in the MAVProxy split: every incoming message is handled in one place
(:meth:`Gateway._handle`), and setpoints go out from one paced control loop
(:meth:`Gateway._tick`) whose slots are ``t_k = t_grid + k / rate`` on ``time.monotonic()``
(time counted, never accumulated). A slot's setpoint is computed as soon as a fresh pose
arrives in it (so the pose-to-setpoint latency is the computation's, not the period's); a
slot that ends without a fresh pose gets its setpoint at its end, from the last pose, which
is how staleness, heartbeat loss and mode changes are acted on even when nothing arrives.

Safety: once engaged, every tick whose pose is stale, whose vehicle heartbeat is lost, whose
vehicle is not in GUIDED or not armed sends an explicit zero setpoint and says why (the
gateway never leaves it to the autopilot's 3 s timeout); so do SIGINT/SIGTERM (through
:meth:`Gateway.request_stop`), the end of the run and any exception. When the cause clears,
tracking resumes with the reference's clock re-anchored where it stopped, so it does not jump.
"""

from __future__ import annotations

import collections
import csv
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from ..core import ReferenceSample, TrackerOutput
from ..core.trajectory import Reference
from ..errors import AgvfmuError
from ..sim.simulation import COLUMNS
from .ardupilot import GUIDED, VELOCITY_YAW_RATE_MASK, mode_name
from .control import Law, Limits, body_setpoint
from .frames import Pose, pose_from_ned, yaw_rate_from_omega
from .link import Link, mavlink
from .plan import TrackingPlan, place_reference

__all__ = ["GatewayConfig", "GatewayError", "GatewayResult", "GatewayStatus", "Gateway", "LOG_COLUMNS"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

LOG_COLUMNS = COLUMNS + ("dv_ref", "domega_ref", "v_sp", "yaw_rate_sp", "pose_age", "state", "wall_time")
"""The ``--log`` CSV: the core's columns (``time`` is the reference's time, s), the reference's
rates (so the law can be re-evaluated from the file), the setpoint sent (forward speed m/s,
MAVLink yaw_rate rad/s clockwise; nan when none was), the pose's age (s), the state and the
monotonic clock (s)."""

_NO_VEHICLE_TYPES = (
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ADSB,
)  # fmt: skip
_RATE_LADDER = (50.0, 40.0, 25.0, 20.0, 10.0, 5.0, 2.0, 1.0)
_STREAMS = (
    (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED"),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE"),
)
_ARMING_COMMANDS = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE)
_PAIRING_MS = 5  # LOCAL_POSITION_NED and ATTITUDE of one pose: ArduPilot stamps them equal


class GatewayError(AgvfmuError, RuntimeError):
    """The gateway cannot go on: no vehicle, a vehicle that will not arm, a broken link."""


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
        Limits on the setpoint (one factor for both, so the curvature is kept). speed_max = 0
        takes the vehicle's WP_SPEED when it answers PARAM_REQUEST_READ.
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
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        for name in ("rate", "pose_stale", "heartbeat_timeout", "connect_timeout", "arm_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name in ("pose_rate", "duration", "speed_max", "yaw_rate_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not (1 <= self.system_id <= 255 and 0 <= self.component_id <= 255):
            raise ValueError("system_id must be in 1..255 and component_id in 0..255")

    @property
    def period(self) -> float:
        return 1.0 / self.rate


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
    pose_rate: float | None = None
    """The pose rate the vehicle accepted, Hz (None if it never acknowledged one)."""
    speed_max: float = 0.0
    latencies: list[float] = field(default_factory=list)
    """Pose arrival to setpoint sent, s, for each pose-triggered tracking tick."""
    counters: dict[str, int] = field(default_factory=dict)
    foreign: int = 0
    """Messages from systems other than the vehicle, ignored."""


@dataclass
class _Part:
    stamp_ms: int
    values: tuple[float, float]
    arrival: float


@dataclass
class _StreamRequest:
    msg_id: int
    name: str
    ladder: list[float]
    sent_at: float = -math.inf
    tries: int = 0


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
        self.vehicle_geometry = plan.scenario.tracker_vehicle()
        self.log_path = log_path
        self.status = GatewayStatus()
        self._stop_reason: str | None = None
        # the vehicle
        self._vehicle: tuple[int, int] | None = None
        self._mode: int | None = None
        self._armed = False
        self._last_heartbeat = -math.inf
        self._wp_speed: float | None = None
        # pose
        self._pos: _Part | None = None
        self._att: _Part | None = None
        self._pose: Pose | None = None
        self._pose_time = -math.inf
        self._pose_stamp: int | None = None
        self._fresh = False
        self._pose_times: collections.deque[float] = collections.deque(maxlen=256)
        # reference and its clock
        self._reference: Reference | None = None
        self._anchor = 0.0
        self._ref_time = 0.0
        self._tracking = False
        # housekeeping
        self._requests: list[_StreamRequest] = []
        self._param_tries = 0
        self._param_sent = -math.inf
        self._arm_sent = -math.inf
        self._last_text = ""
        self._text_chunks: dict[int, list[str]] = {}
        self._arm_started = math.inf
        self._state = "connecting"
        self._result = GatewayResult(reason="")
        # the control slots: t_k = grid0 + k / rate
        self._start = self._grid0 = 0.0
        self._served = -1
        self._served_by_arrival = False
        self._log_file: IO[str] | None = None
        self._writer: Any = None

    # -- public -------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop (a signal handler may call this): it sends a stop and returns."""
        self._stop_reason = reason

    def run(self) -> GatewayResult:
        """Run until the duration is tracked, :meth:`request_stop`, or an error; always stops."""
        c = self.config
        start = time.monotonic()
        self._start = start
        self._grid0 = start
        self._served = -1
        self._served_by_arrival = False
        heartbeats = 0
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log_file = self.log_path.open("w", newline="", encoding="utf-8", buffering=1)
            self._writer = csv.writer(self._log_file)
            self._writer.writerow(LOG_COLUMNS)
        try:
            while self._stop_reason is None:
                now = time.monotonic()
                if now >= start + heartbeats * 1.0:
                    self._send_heartbeat()
                    heartbeats += 1
                self._housekeeping(now)
                slot_end = self._grid0 + (self._served + (1 if self._fresh else 2)) * c.period
                wake = min(slot_end, start + heartbeats * 1.0)
                if self.link.wait(wake - now):
                    messages = self.link.receive()
                    if not messages and self.link.drop_closed_peer():
                        raise GatewayError(f"the vehicle closed the connection {self.link.url}")
                    for msg in messages:
                        self._handle(msg)
                now = time.monotonic()
                slot = math.floor((now - self._grid0) * c.rate)
                if self._fresh and slot > self._served:
                    self._tick(now, slot, True)
                elif self._fresh and not self._served_by_arrival:
                    # this slot went to a late pose or the watchdog, so the pose stream's phase
                    # has slid against the slots: put poses mid-slot again instead of waiting
                    self._grid0 = self._pose_time - 0.5 * c.period
                    self._tick(now, math.floor((now - self._grid0) * c.rate), True)
                elif slot > self._served + 1:
                    self._tick(now, slot - 1, False)
        except BaseException as error:
            reason = "interrupted" if isinstance(error, KeyboardInterrupt) else f"error: {error}"
            self._final_stop(reason)
            raise
        else:
            self._final_stop(self._stop_reason or "stopped")
        finally:
            if self._log_file is not None:
                self._log_file.close()
        return self._result

    # -- receiving: the one place -------------------------------------------------------

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._vehicle is None and kind == "HEARTBEAT":
            if msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in _NO_VEHICLE_TYPES:
                self._vehicle = source
                log.info("vehicle: system %d component %d, type %d", *source, msg.type)
                self._start_requests(msg._arrival)
        if source != self._vehicle:
            self._result.foreign += 1
            return
        if kind == "HEARTBEAT":
            self._last_heartbeat = msg._arrival
            mode = int(msg.custom_mode)
            if mode != self._mode and self._mode is not None:
                log.info("vehicle mode %s -> %s", mode_name(self._mode), mode_name(mode))
            self._mode = mode
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed != self._armed:
                log.info("vehicle %s", "armed" if armed else "disarmed")
            self._armed = armed
            self.status.mode, self.status.armed = mode_name(mode), armed
        elif kind == "LOCAL_POSITION_NED":
            self._pos = _Part(int(msg.time_boot_ms), (msg.x, msg.y), msg._arrival)
            self._pair_pose()
        elif kind == "ATTITUDE":
            self._att = _Part(int(msg.time_boot_ms), (msg.yaw, msg.yawspeed), msg._arrival)
            self._pair_pose()
        elif kind == "COMMAND_ACK":
            self._on_ack(msg)
        elif kind == "STATUSTEXT":
            text = self._statustext(msg)
            if text is None:
                return
            self._last_text = self.status.statustext = text
            level = logging.WARNING if msg.severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
            log.log(level, "vehicle says: %s", text)
        elif kind == "PARAM_VALUE" and str(msg.param_id).rstrip("\x00") == "WP_SPEED":
            if self._wp_speed is None:
                log.info("vehicle WP_SPEED = %.3g m/s", msg.param_value)
            self._wp_speed = float(msg.param_value)

    def _statustext(self, msg: Any) -> str | None:
        """The text of a STATUSTEXT, joining MAVLink 2 chunks (same id; the last is short)."""
        text = str(msg.text).rstrip("\x00")
        chunk_id = int(getattr(msg, "id", 0))
        if chunk_id == 0:
            return text
        parts = self._text_chunks.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) == 50 and len(parts) < 8:
            return None
        del self._text_chunks[chunk_id]
        return "".join(parts)

    def _pair_pose(self) -> None:
        pos, att = self._pos, self._att
        if pos is None or att is None or abs(pos.stamp_ms - att.stamp_ms) > _PAIRING_MS:
            return
        stamp = max(pos.stamp_ms, att.stamp_ms)
        if stamp == self._pose_stamp:
            return
        self._pose = pose_from_ned(pos.values[0], pos.values[1], att.values[0])
        self._pose_stamp = stamp
        self._pose_time = max(pos.arrival, att.arrival)
        self._pose_times.append(self._pose_time)
        self._fresh = True

    def _on_ack(self, msg: Any) -> None:
        accepted = msg.result == mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and self._requests:
            request = self._requests[0]
            rate = request.ladder[0]
            if accepted:
                log.info("vehicle streams %s at %g Hz", request.name, rate)
                previous = self._result.pose_rate
                self._result.pose_rate = rate if previous is None else min(rate, previous)
                self._requests.pop(0)
            else:
                request.ladder.pop(0)
                log.warning("vehicle refused %s at %g Hz (result %d)", request.name, rate, msg.result)
                if not request.ladder:
                    log.warning("vehicle accepts no rate for %s; using what it sends", request.name)
                    self._requests.pop(0)
            if self._requests:
                self._requests[0].sent_at = -math.inf
                self._requests[0].tries = 0
        elif msg.command in _ARMING_COMMANDS and not accepted:
            what = "arming" if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM else "GUIDED"
            said = f": {self._last_text}" if self._last_text else ""
            log.warning("vehicle refused %s (result %d)%s", what, msg.result, said)

    # -- periodic work --------------------------------------------------------------------

    def _start_requests(self, now: float) -> None:
        c = self.config
        rate = c.pose_rate or c.rate
        ladder = [rate] + [r for r in _RATE_LADDER if r < rate]
        self._requests = [_StreamRequest(msg_id, name, list(ladder)) for msg_id, name in _STREAMS]
        self._arm_started = now

    def _housekeeping(self, now: float) -> None:
        c = self.config
        if self._vehicle is None:
            if now - self._start > c.connect_timeout:
                raise GatewayError(
                    f"no HEARTBEAT from a vehicle on {self.link.url} within {c.connect_timeout:g} s"
                )
            return
        target = self._vehicle
        mav = self.link.mav
        if self._requests and now - self._requests[0].sent_at >= 1.0:
            request = self._requests[0]
            if request.tries >= 5:
                log.warning("no answer to the %s rate request; going on without it", request.name)
                self._requests.pop(0)
            else:
                interval_us = 1e6 / request.ladder[0]
                self.link.send(
                    mav.command_long_encode(
                        *target, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, request.tries,
                        request.msg_id, interval_us, 0, 0, 0, 0, 0,
                    )
                )  # fmt: skip
                request.sent_at, request.tries = now, request.tries + 1
        if self._wp_speed is None and self._param_tries < 3 and now - self._param_sent >= 1.0:
            self.link.send(mav.param_request_read_encode(*target, b"WP_SPEED", -1))
            self._param_sent, self._param_tries = now, self._param_tries + 1
        if c.arm and not self._result.engaged and not (self._mode == GUIDED and self._armed):
            if now - self._arm_started > c.arm_timeout:
                raise GatewayError(
                    f"the vehicle did not enter GUIDED and arm within {c.arm_timeout:g} s"
                    + (f" (it said: {self._last_text})" if self._last_text else "")
                )
            if now - self._arm_sent >= 1.0:
                if self._mode != GUIDED:
                    self.link.send(
                        mav.command_long_encode(
                            *target, mavlink.MAV_CMD_DO_SET_MODE, 0,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, 0, 0, 0, 0, 0,
                        )
                    )  # fmt: skip
                else:
                    self.link.send(
                        mav.command_long_encode(
                            *target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                        )
                    )
                self._arm_sent = now

    # -- control: the one paced loop ------------------------------------------------------

    def _limits(self) -> Limits:
        c = self.config
        speed = c.speed_max
        if self._wp_speed is not None and self._wp_speed > 0.0:
            speed = min(speed, self._wp_speed) if speed > 0.0 else self._wp_speed
        return Limits(speed, c.yaw_rate_max)

    def _stop_cause(self, now: float) -> str | None:
        c = self.config
        if self._vehicle is None:
            return "no vehicle"
        if now - self._last_heartbeat > c.heartbeat_timeout:
            return "vehicle heartbeat lost"
        if self._pose is None:
            return "no pose yet"
        if now - self._pose_time > c.pose_stale:
            return "pose stale"
        if self._mode != GUIDED:
            return f"mode {mode_name(self._mode)}, not GUIDED"
        if not self._armed:
            return "disarmed"
        return None

    def _tick(self, now: float, slot: int, pose_triggered: bool) -> None:
        c = self.config
        self._served = slot
        self._served_by_arrival = pose_triggered and self._pose_time >= self._grid0 + slot * c.period
        self._fresh = False
        self._result.ticks += 1
        cause = self._stop_cause(now)
        sample: ReferenceSample | None = None
        output: TrackerOutput | None = None
        setpoint: tuple[float, float] | None = None
        if cause is None:
            pose = self._pose
            assert pose is not None
            if self._reference is None:
                self._engage(pose)
            elif not self._tracking:
                self._anchor = self._pose_time - self._ref_time
                log.info("resuming at reference time %.3f s", self._ref_time)
            self._tracking = True
            self._ref_time = self._pose_time - self._anchor
            assert self._reference is not None
            sample = self._reference.sample(self._ref_time)
            output = self.law(sample, pose)
            v, omega, _ = body_setpoint(output, self.vehicle_geometry, self._limits())
            setpoint = (v, yaw_rate_from_omega(omega))
            self._send_setpoint(*setpoint)
            if pose_triggered:
                self._result.latencies.append(time.monotonic() - self._pose_time)
            self._set_state("tracking")
            self.status.x_e, self.status.y_e, self.status.theta_e = output.x_e, output.y_e, output.theta_e
            self.status.v, self.status.omega = v, omega
            if c.duration > 0.0 and self._ref_time >= c.duration:
                self._stop_reason = self._stop_reason or f"tracked {c.duration:g} s"
        elif self._result.engaged:
            if self._tracking:
                self._tracking = False
            setpoint = (0.0, 0.0)
            self._send_setpoint(0.0, 0.0)
            self._set_state(f"stopped: {cause}")
            self.status.v = self.status.omega = 0.0
        else:
            self._set_state(f"waiting: {cause}")
        self._update_pose_rate(now)
        self._write_row(now, sample, output, setpoint)

    def _engage(self, pose: Pose) -> None:
        reference = self.plan.reference()
        if not self.config.absolute:
            reference = place_reference(reference, self.plan.start_pose, pose, 0.0)
        self._reference = reference
        self._anchor = self._pose_time
        self._ref_time = 0.0
        self._result.engaged = True
        self._grid0 = self._pose_time - 0.5 * self.config.period  # poses land mid-slot
        self._served = math.floor((time.monotonic() - self._grid0) * self.config.rate)
        self._served_by_arrival = True
        log.info(
            "engaged at x=%.3f m, y=%.3f m, theta=%.3f rad (%s)",
            pose.x, pose.y, pose.theta, "absolute" if self.config.absolute else "relative",
        )  # fmt: skip

    def _set_state(self, state: str) -> None:
        if state != self._state:
            level = logging.WARNING if state.startswith("stopped") else logging.INFO
            log.log(level, "%s", state if not state.startswith("stopped") else f"zero setpoints: {state}")
            self._state = state
        self.status.state = state

    def _update_pose_rate(self, now: float) -> None:
        recent = [t for t in self._pose_times if now - t <= 1.0]
        self.status.pose_rate = float(len(recent))

    # -- sending ----------------------------------------------------------------------

    def _send_setpoint(self, v: float, yaw_rate: float) -> None:
        target = self._vehicle
        if target is None:
            return
        boot_ms = int((time.monotonic() - self._start) * 1000.0) & 0xFFFFFFFF
        self.link.send(
            self.link.mav.set_position_target_local_ned_encode(
                boot_ms, *target, mavlink.MAV_FRAME_BODY_NED, VELOCITY_YAW_RATE_MASK,
                0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate,
            )
        )  # fmt: skip
        self._result.setpoints += 1
        if v == 0.0 and yaw_rate == 0.0:
            self._result.zero_setpoints += 1

    def _send_heartbeat(self) -> None:
        self.link.send(
            self.link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
            )  # fmt: skip
        )

    def _final_stop(self, reason: str) -> None:
        """Zero setpoints (three, one period apart) if the vehicle was ever commanded."""
        self._result.reason = reason
        self._result.counters = self.link.counters.as_dict()
        self._result.speed_max = self._limits().speed_max
        if not self._result.engaged:
            self._set_state(f"finished: {reason}")
            return
        log.warning("stopping: %s", reason)
        try:
            for i in range(3):
                if i:
                    time.sleep(self.config.period)
                self._send_setpoint(0.0, 0.0)
        except OSError as error:  # the link itself may be what failed
            log.error("could not send the stop: %s", error)
        self._tracking = False
        self.status.state = self._state = f"stopped: {reason}"
        self._write_row(time.monotonic(), None, None, (0.0, 0.0))

    def _write_row(
        self,
        now: float,
        sample: ReferenceSample | None,
        output: TrackerOutput | None,
        setpoint: tuple[float, float] | None,
    ) -> None:
        if self._writer is None:
            return
        nan = math.nan
        pose = self._pose or Pose(nan, nan, nan)
        ref = sample or ReferenceSample(nan, nan, nan, nan, nan, nan, nan)
        out = output or TrackerOutput(nan, nan, nan, nan, nan, nan, nan, False)
        t = self._ref_time if sample is not None else nan
        row = (
            t, ref.x, ref.y, ref.theta, ref.v, ref.omega, pose.x, pose.y, pose.theta,
            out.x_e, out.y_e, out.theta_e, out.v_cmd, out.omega_cmd, out.omega_left, out.omega_right,
            ref.dv, ref.domega,
        )  # fmt: skip
        sp = setpoint or (nan, nan)
        self._writer.writerow(
            [repr(float(v)) for v in row]
            + [repr(float(sp[0])), repr(float(sp[1])), repr(now - self._pose_time), self._state, repr(now)]
        )
