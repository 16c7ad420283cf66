"""The onboard script's loop in Python, made of the gateway's own parts: what the script is held to.

:class:`OnboardTwin` does on each update what the generated Lua does (``template.lua``), with
the objects the gateway and the simulators use instead of the script's traced kernels and
hand-written glue: :func:`~agvfmu.mavlink.frames.pose_from_ned`,
:func:`~agvfmu.mavlink.plan.place_reference`, the reference's ``sample``,
:class:`~agvfmu.mavlink.pipeline.CommandPipeline` (the gateway's one command pipeline: limits,
the car-like mapping, prediction, channel alignment), :func:`agvfmu.core.track` and
:class:`~agvfmu.mavlink.safety.FaultWatch`. Fed the same vehicle state at the same
milliseconds, the script must send the same commands and log the same numbers (the tests run
both, the script in a Lua interpreter, in double precision).

Where the onboard loop differs from the gateway's, on purpose: every stop ends the run (the
gateway resumes after a pose gap or a mode change); updates further apart than AGV_STALE stop it
(the gateway's stale pose). The limits and what counts as pinned are the gateway's (the law's
own command beyond a limit; a car asked for its full steering by the mapping is no fault).
Where the script may differ from the twin: after an update more
than ``MAX_SUBSTEPS`` sub-steps late its predictor takes longer sub-steps (bounded work).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..core import Gains, ReferenceSample, TrackerOutput, track, tracking_error
from ..mavlink.ardupilot import GUIDED, HOLD, mode_name
from ..mavlink.control import Limits
from ..mavlink.frames import (
    Pose,
    omega_from_yaw_rate,
    pose_from_ned,
    speed_from_ned_velocity,
    yaw_rate_from_omega,
)
from ..mavlink.pipeline import CommandPipeline
from ..mavlink.plan import place_reference
from ..mavlink.pose import StampedPose
from ..mavlink.safety import FINAL_STOP_SETPOINTS, FaultLimits, FaultWatch
from .script import OnboardPlan, cause, parameter_defaults

__all__ = ["VehicleState", "TickRecord", "OnboardTwin"]


@dataclass
class VehicleState:
    """What the script reads of the vehicle at an update: mode, armed, EKF health, the pose.

    ``ned`` is (north m, east m, yaw rad) from the EKF origin, None without an origin.
    """

    mode: int = GUIDED
    armed: bool = True
    healthy: bool = True
    ned: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
    velocity: tuple[float, float] | None = None
    """The EKF's velocity (north m/s, east m/s), None when it has none."""
    params: dict[str, float] = field(default_factory=lambda: {"WP_SPEED": 2.0, "ATC_STR_RAT_MAX": 120.0})
    """The vehicle's own parameters the script reads when a run starts."""


@dataclass
class TickRecord:
    """One tracking tick: the reference and pose, the law's output, what was sent, the pose-instant error."""

    run: int
    tick: int
    t_law: float
    sample: ReferenceSample
    pose: Pose
    output: TrackerOutput
    law_pose: Pose
    lead: float
    v_sent: float
    yaw_rate_sent: float
    turn_rate_deg: float
    pose_time: float
    sample_at_pose: tuple[float, float, float]
    error_at_pose: tuple[float, float, float]


class OnboardTwin:
    """The script's loop: call :meth:`update` with the vehicle's state at each update's milliseconds.

    Parameters
    ----------
    plan : OnboardPlan
    params : dict, optional
        The script's parameters by full name (``AGV_K1``...): its defaults, updated by these.
    """

    def __init__(self, plan: OnboardPlan, params: dict[str, float] | None = None) -> None:
        self.plan = plan
        self.params = parameter_defaults(plan)
        self.params.update(params or {})
        self.commands: list[tuple[float, float]] = []
        """(turn rate deg/s clockwise, speed m/s) as sent with set_desired_turn_rate_and_speed."""
        self.texts: list[str] = []
        self.ticks: list[TickRecord] = []
        self.stops: list[tuple[int, int, str]] = []
        """(run, tick, cause key) of each stop."""
        self.modes: list[int] = []
        """Modes the script set (HOLD after a run)."""
        self.run = 0
        self._state = "idle"
        self._zeros_left = 0
        self._t0_ms = 0
        self._tick = 0

    # -- the script's update ------------------------------------------------------------

    def update(self, now_ms: int, vehicle: VehicleState) -> None:
        if self._state == "running":
            self._track(now_ms - self._t0_ms, vehicle)
        elif self._state == "stopping":
            self._send(0.0, 0.0)
            self._zeros_left -= 1
            if self._zeros_left <= 0:
                if self.params["AGV_EXIT"] > 0.5 and vehicle.mode == GUIDED:
                    self.modes.append(HOLD)
                self.params["AGV_ENABLE"] = 0.0
                self._state = "idle"
        elif self.params["AGV_ENABLE"] > 0.5:
            self._start(now_ms, vehicle)

    def _send(self, turn_deg: float, v: float) -> None:
        self.commands.append((turn_deg, v))

    def _vehicle_cause(self, vehicle: VehicleState) -> tuple[str, tuple[Any, ...]] | None:
        if vehicle.mode != GUIDED:
            return "mode", (mode_name(vehicle.mode),)
        if not vehicle.armed:
            return "disarmed", ()
        if not vehicle.healthy:
            return "ekf", ()
        return None

    def _text(self, key: str, numbers: tuple[Any, ...]) -> str:
        return cause(key).text % numbers[: cause(key).text.count("%")]

    def _refuse(self, key: str, numbers: tuple[Any, ...] = ()) -> None:
        self.texts.append("AGV: not started: " + self._text(key, numbers))
        self.params["AGV_ENABLE"] = 0.0

    def _start(self, now_ms: int, vehicle: VehicleState) -> None:
        found = self._vehicle_cause(vehicle)
        if found is not None:
            return self._refuse(*found)
        if vehicle.ned is None:
            return self._refuse("no_position")
        pose = pose_from_ned(*vehicle.ned)
        if not all(math.isfinite(v) for v in pose):
            return self._refuse("pose_not_finite")
        p, plan = self.params, self.plan
        gains = tuple(p[f"AGV_K{i}"] for i in range(1, 5))
        if not all(k > 0.0 for k in gains):
            return self._refuse("gains")
        wp_speed = vehicle.params.get("WP_SPEED")
        speed_max = p["AGV_SPD_MAX"]
        if wp_speed is not None and math.isfinite(wp_speed) and wp_speed > 0.0:
            speed_max = min(speed_max, wp_speed) if speed_max > 0.0 else wp_speed
        if not (math.isfinite(speed_max) and speed_max > 0.0):
            return self._refuse("no_speed_limit")
        yaw_rate_max = p["AGV_YAW_MAX"]
        turn = vehicle.params.get("ATC_STR_RAT_MAX")
        if turn is not None and math.isfinite(turn) and turn > 0.0:
            yaw_rate_max = min(yaw_rate_max, math.radians(turn)) if yaw_rate_max > 0.0 else math.radians(turn)
        if not (math.isfinite(yaw_rate_max) and yaw_rate_max > 0.0):
            return self._refuse("no_yaw_rate_limit")
        self.limits = Limits(speed_max, yaw_rate_max)
        self.duration = p["AGV_DUR"]
        self.faults = FaultWatch(
            FaultLimits(
                max_error=p["AGV_MAX_ERR"], heading_error_max=p["AGV_HDG_MAX"], pinned_time=p["AGV_PIN_TIME"],
                jump_margin=p["AGV_JUMP"], converged_error=plan.fault_limits.converged_error,
                converged_time=plan.fault_limits.converged_time,
            )
        )  # fmt: skip
        self.gains = Gains(*gains)
        if p["AGV_ABS"] > 0.5:
            self.reference = plan.reference
        else:
            self.reference = place_reference(plan.reference, plan.start_pose, pose, 0.0)
        self.pipeline = CommandPipeline(plan.vehicle, plan.response, plan.predict, p["AGV_VBIAS"] > 0.5)
        self.pipeline.start(0.0)
        self.run += 1
        self._tick = 0
        self._last_ms = 0
        self._t0_ms = now_ms
        self._state = "running"
        self.texts.append(f"AGV: run {self.run} started at {pose.x:.2f}, {pose.y:.2f}, {pose.theta:.2f}")
        self._track(0, vehicle)

    def _finish(self, key: str, numbers: tuple[Any, ...] = ()) -> None:
        self._send(0.0, 0.0)
        self.texts.append(f"AGV: run {self.run} stop: " + self._text(key, numbers))
        self.stops.append((self.run, self._tick, key))
        self._state = "stopping"
        self._zeros_left = FINAL_STOP_SETPOINTS - 1

    def _track(self, ms: int, vehicle: VehicleState) -> None:
        self._tick += 1
        now = ms * 0.001
        found = self._vehicle_cause(vehicle)
        if self.params["AGV_ENABLE"] < 0.5:
            found = ("stopped", ())
        if found is not None:
            return self._finish(*found)
        if (ms - self._last_ms) * 0.001 > self.params["AGV_STALE"]:
            return self._finish("stale", ((ms - self._last_ms) * 0.001,))
        self._last_ms = ms
        if vehicle.ned is None:
            return self._finish("no_position")
        pose = pose_from_ned(*vehicle.ned)
        previous = self.faults._previous
        message = self.faults.pose(StampedPose(pose, ms, now), self.limits.speed_max)
        if message is not None:
            if not all(math.isfinite(v) for v in pose):
                return self._finish("pose_not_finite")
            assert previous is not None
            dt = max((ms - previous.stamp_ms) * 1e-3, now - previous.arrival, 0.0)
            return self._finish(
                "pose_jump", (math.hypot(pose.x - previous.pose.x, pose.y - previous.pose.y), dt)
            )
        if vehicle.velocity is not None:
            self.pipeline.observe(now, pose, speed_from_ned_velocity(*vehicle.velocity, pose.theta))
        law_input = self.pipeline.law_input(pose, now, now)
        law_pose, lead = law_input.pose, law_input.lead
        t_law = now + lead
        sample = self.reference.sample(t_law)
        output = track(sample, law_pose.x, law_pose.y, law_pose.theta, self.gains, self.plan.vehicle)
        if self.faults.output(output) is not None:
            return self._finish("law_not_finite")
        law = self.pipeline.limit(output, self.limits)
        message = self.faults.tracking(now, output, law.pinned)
        if message is not None:
            key = message.split()[0]
            error = math.hypot(output.x_e, output.y_e)
            if key == "position":
                return self._finish("diverging", (error,))
            if key == "heading":
                return self._finish("heading", (output.theta_e,))
            assert self.faults._pinned_since is not None
            return self._finish("pinned", (now - self.faults._pinned_since,))
        command = self.pipeline.send(now, law, sample, self.limits)
        v, w = command.setpoint.v, omega_from_yaw_rate(command.setpoint.yaw_rate)
        yaw_rate = yaw_rate_from_omega(w)
        turn_deg = math.degrees(yaw_rate)
        self._send(turn_deg, v)
        pose_time = now - (self.plan.response.pose_delay if self.plan.response is not None else 0.0)
        at_pose = self.reference.sample(pose_time)
        x_e, y_e, theta_e = tracking_error(pose.x, pose.y, pose.theta, at_pose.x, at_pose.y, at_pose.theta)
        self.ticks.append(
            TickRecord(
                self.run, self._tick, t_law, sample, pose, output, law_pose, lead, v, yaw_rate, turn_deg,
                pose_time, (at_pose.x, at_pose.y, at_pose.theta), (x_e, y_e, theta_e),
            )
        )  # fmt: skip
        if self.duration > 0.0 and now >= self.duration:
            self._finish("tracked", (self.duration,))
        return None
