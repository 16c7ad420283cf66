"""When the gateway may command motion, and what it sends when it may not.

A wrong command is worse than no command: every control tick asks :meth:`SafetyRules.stop_cause`
whether anything forbids tracking (no vehicle, its heartbeat lost, no pose or a stale one,
not GUIDED, disarmed), and :func:`decide` turns the answer into the tick's action. Once the
gateway has engaged, a cause means an explicit zero setpoint, every tick, with the cause said
(it never leaves the stop to the autopilot's setpoint timeout); before, it means waiting. The
run's end (its duration tracked, a signal, an exception) is a stop too:
:data:`FINAL_STOP_SETPOINTS` zero setpoints, one period apart, if the vehicle was ever
commanded.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .ardupilot import GUIDED, Setpoint, mode_name
from .vehicle import VehicleTracker

__all__ = ["ZERO", "FINAL_STOP_SETPOINTS", "Action", "Decision", "SafetyRules", "decide"]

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


@dataclass(frozen=True)
class SafetyRules:
    """The limits that stop tracking: s since the last pose and since the vehicle's last HEARTBEAT."""

    pose_stale: float = 0.5
    heartbeat_timeout: float = 2.0

    def __post_init__(self) -> None:
        for name in ("pose_stale", "heartbeat_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")

    def stop_cause(self, now: float, vehicle: VehicleTracker, pose_time: float | None) -> str | None:
        """Why no motion may be commanded at ``now`` (monotonic s), or None when it may.

        ``pose_time`` is the arrival (monotonic s) of the latest pose, None before the first.
        """
        if vehicle.system is None:
            return "no vehicle"
        if vehicle.heartbeat_age(now) > self.heartbeat_timeout:
            return "vehicle heartbeat lost"
        if pose_time is None:
            return "no pose yet"
        if now - pose_time > self.pose_stale:
            return "pose stale"
        if vehicle.mode != GUIDED:
            return f"mode {mode_name(vehicle.mode)}, not GUIDED"
        if not vehicle.armed:
            return "disarmed"
        return None


def decide(cause: str | None, engaged: bool) -> Decision:
    """Track when nothing forbids it; otherwise stop (zero setpoint) once engaged, else wait."""
    if cause is None:
        return Decision(Action.TRACK)
    return Decision(Action.STOP if engaged else Action.WAIT, cause)
