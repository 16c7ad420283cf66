"""What the gateway sends when it may not command motion, and the faults that end a run.

A wrong command is worse than no command: every control tick asks the vehicle session
(:meth:`~.session.VehicleSession.motion_cause`) whether anything forbids motion (no vehicle, its
heartbeat lost, its limits or pose rate not known yet, no pose or a stale one, not GUIDED,
disarmed, a pose fault), and :func:`decide` turns the answer into the tick's action. Once the
gateway has engaged, a cause means an explicit zero setpoint, every tick, with the cause said
(it never leaves the stop to the autopilot's setpoint timeout); before, it means waiting. The
run's end (its duration tracked, a signal, an exception) is a stop too:
:data:`FINAL_STOP_SETPOINTS` zero setpoints, one period apart, if the vehicle was ever
commanded.

Some causes end the run instead (a *fault*: :class:`FaultWatch`): nonsense in what comes in or
goes out, and a loop that is diverging. The rules, each checked every tracking tick:

- a pose with a non-finite x, y or heading, or whose position moved from the previous pose by
  more than ``speed_max * dt + jump_margin`` (dt from the vehicle's time stamps, or from the
  arrivals when longer; ``speed_max`` the speed limit in force): the vehicle cannot have done it;
- a tracker output with a non-finite number (InProcessLaw and FMULaw alike);
- a position error hypot(x_e, y_e) more than ``max_error`` above the smallest since engaging
  (with the reference placed on the vehicle, as by default, that is ``max_error`` itself);
- once converged (the position error below ``converged_error`` for ``converged_time`` s), a
  heading error |theta_e| beyond ``heading_error_max``;
- the command held at its limits (the vehicle's speed or yaw-rate limit scaled it, or the
  tracker's wheel-speed limit saturated it) on every tick for longer than ``pinned_time``.

The gateway then sends zero setpoints and ends the run with the fault as its reason.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ..core import TrackerOutput
from .ardupilot import Setpoint
from .control import non_finite
from .pose import StampedPose

__all__ = [
    "ZERO", "FINAL_STOP_SETPOINTS", "Action", "Decision", "decide",
    "FaultLimits", "FaultWatch",
]  # fmt: skip

ZERO = Setpoint(0.0, 0.0)
"""The explicit stop: forward speed and yaw rate zero."""

FINAL_STOP_SETPOINTS = 3
"""Zero setpoints sent, one control period apart, when the run ends after engaging."""


class Action(enum.Enum):
    TRACK = "tracking"
    STOP = "stopped"
    WAIT = "waiting"


@dataclass(frozen=True)
class Decision:
    """What a control tick does, and the state it reports (``tracking``, ``stopped: CAUSE``, ...)."""

    action: Action
    cause: str | None = None

    @property
    def state(self) -> str:
        return self.action.value if self.cause is None else f"{self.action.value}: {self.cause}"


def decide(cause: str | None, engaged: bool) -> Decision:
    """Track when nothing forbids it; otherwise stop (zero setpoint) once engaged, else wait."""
    if cause is None:
        return Decision(Action.TRACK)
    return Decision(Action.STOP if engaged else Action.WAIT, cause)


@dataclass(frozen=True)
class FaultLimits:
    """The bounds beyond which the run ends (see the module's documentation for the rules).

    Attributes
    ----------
    max_error : float
        m, position error allowed above the smallest one since engaging.
    heading_error_max : float
        rad, heading error allowed once converged.
    converged_error, converged_time : float
        m and s: converged once the position error stayed below ``converged_error`` this long.
    pinned_time : float
        s the command may stay at its limits.
    jump_margin : float
        m a pose may move beyond what the speed limit allows (estimator corrections, noise).
    """

    max_error: float = 1.0
    heading_error_max: float = 1.0
    converged_error: float = 0.25
    converged_time: float = 2.0
    pinned_time: float = 1.0
    jump_margin: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_error", "heading_error_max", "converged_error", "pinned_time", "jump_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not (math.isfinite(self.converged_time) and self.converged_time >= 0.0):
            raise ValueError(f"converged_time must be >= 0, got {self.converged_time!r}")


class FaultWatch:
    """Watches poses and tracker outputs for the faults that end a run; each check names its fault."""

    def __init__(self, limits: FaultLimits | None = None) -> None:
        self.limits = limits or FaultLimits()
        self._previous: StampedPose | None = None
        self.smallest_error = math.inf
        """m, the smallest position error since engaging."""
        self.converged = False
        self._inside_since: float | None = None
        self._pinned_since: float | None = None

    def pose(self, pose: StampedPose, speed_max: float | None) -> str | None:
        """The fault of a new pose, or None.

        ``speed_max`` (m/s, finite and > 0) bounds the jump from the previous pose; None only while
        the limits are not known yet, when nothing may move the vehicle (then only finiteness is
        checked). There is no "no limit": a jump check always has a bound.
        """
        if speed_max is not None and not (math.isfinite(speed_max) and speed_max > 0.0):
            raise ValueError(
                f"the pose-jump check needs a speed limit that is finite and > 0, got {speed_max!r}"
            )
        for name, value, unit in (
            ("x (east)", pose.pose.x, "m"),
            ("y (north)", pose.pose.y, "m"),
            ("heading (yaw)", pose.pose.theta, "rad"),
        ):
            if not math.isfinite(value):
                return f"pose not finite: {name} = {value!r} {unit}"
        previous, self._previous = self._previous, pose
        if previous is None or speed_max is None:
            return None
        dt = max((pose.stamp_ms - previous.stamp_ms) * 1e-3, pose.arrival - previous.arrival, 0.0)
        jump = math.hypot(pose.pose.x - previous.pose.x, pose.pose.y - previous.pose.y)
        allowed = speed_max * dt + self.limits.jump_margin
        if jump > allowed:
            return f"pose jumped {jump:.3g} m in {dt:.3g} s (at most {allowed:.3g} m at {speed_max:.3g} m/s)"
        return None

    @staticmethod
    def output(output: TrackerOutput) -> str | None:
        """The fault of a tracker output with a number that is not finite, or None."""
        bad = non_finite(output)
        return None if bad is None else f"law output not finite: {bad}"

    def tracking(self, now: float, output: TrackerOutput, at_limits: bool) -> str | None:
        """The divergence fault of a (finite) tracker output at ``now`` (monotonic s), or None.

        ``at_limits``: the setpoint made of it was held at a limit (speed, yaw rate or the
        tracker's wheel speeds).
        """
        lim = self.limits
        error = math.hypot(output.x_e, output.y_e)
        self.smallest_error = min(self.smallest_error, error)
        if error > self.smallest_error + lim.max_error:
            return f"position error {error:.3g} m: diverging (max error {lim.max_error:g} m)"
        if error < lim.converged_error:
            self._inside_since = now if self._inside_since is None else self._inside_since
            self.converged = self.converged or now - self._inside_since >= lim.converged_time
        else:
            self._inside_since = None
        if self.converged and abs(output.theta_e) > lim.heading_error_max:
            return (
                f"heading error {output.theta_e:+.3g} rad after convergence "
                f"(max {lim.heading_error_max:g} rad)"
            )
        if at_limits:
            self._pinned_since = now if self._pinned_since is None else self._pinned_since
            pinned = now - self._pinned_since
            if pinned > lim.pinned_time:
                return f"commands pinned at their limits for {pinned:.2f} s (max {lim.pinned_time:g} s)"
        else:
            self._pinned_since = None
        return None

    def paused(self) -> None:
        """Tracking stopped (a stop cause): the pinned and convergence timers start again."""
        self._pinned_since = self._inside_since = None
