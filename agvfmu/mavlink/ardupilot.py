"""ArduPilot Rover's MAVLink vocabulary the gateway and the simulated rover share."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .link import mavlink

__all__ = [
    "GUIDED",
    "HOLD",
    "MANUAL",
    "MODE_NAMES",
    "VELOCITY_YAW_RATE_MASK",
    "ACCEL_IGNORE",
    "Setpoint",
    "command_long",
    "mode_name",
]

MANUAL = mavlink.ROVER_MODE_MANUAL
HOLD = mavlink.ROVER_MODE_HOLD
GUIDED = mavlink.ROVER_MODE_GUIDED
MODE_NAMES: dict[int, str] = {
    value: name[len("ROVER_MODE_") :]
    for name, value in vars(mavlink).items()
    if name.startswith("ROVER_MODE_") and name != "ROVER_MODE_ENUM_END"
}

ACCEL_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
"""ArduPilot drops a setpoint with none of them set ("set ACC_IGNORE in mask")."""

VELOCITY_YAW_RATE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | ACCEL_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
"""type_mask of a velocity + yaw-rate setpoint: position, acceleration and yaw ignored."""


def mode_name(mode: int | None) -> str:
    if mode is None:
        return "unknown"
    return MODE_NAMES.get(mode, f"mode {mode}")


@dataclass(frozen=True)
class Setpoint:
    """A velocity + yaw-rate setpoint: forward speed (m/s) and MAVLink yaw_rate (rad/s, clockwise)."""

    v: float
    yaw_rate: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.v) and math.isfinite(self.yaw_rate)):
            raise ValueError(f"a setpoint must be finite, got v={self.v!r}, yaw_rate={self.yaw_rate!r}")

    @property
    def is_zero(self) -> bool:
        return self.v == 0.0 and self.yaw_rate == 0.0

    def message(self, time_boot_ms: int, target: tuple[int, int]) -> Any:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED with :data:`VELOCITY_YAW_RATE_MASK`."""
        return mavlink.MAVLink_set_position_target_local_ned_message(
            time_boot_ms & 0xFFFFFFFF, *target, mavlink.MAV_FRAME_BODY_NED, VELOCITY_YAW_RATE_MASK,
            0.0, 0.0, 0.0, self.v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.yaw_rate,
        )  # fmt: skip


def command_long(target: tuple[int, int], command: int, *params: float, confirmation: int = 0) -> Any:
    """COMMAND_LONG of ``command`` to (system, component); missing parameters are 0."""
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG has 7 parameters, got {len(params)}")
    padded = [float(p) for p in params] + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(*target, command, confirmation, *padded)
