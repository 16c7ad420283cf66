"""ArduPilot Rover's MAVLink vocabulary the gateway and the simulated rover share (DESIGN §8)."""

from __future__ import annotations

from .link import mavlink

__all__ = [
    "GUIDED",
    "HOLD",
    "MANUAL",
    "MODE_NAMES",
    "VELOCITY_YAW_RATE_MASK",
    "ACCEL_IGNORE",
    "mode_name",
]

MANUAL = mavlink.ROVER_MODE_MANUAL
HOLD = mavlink.ROVER_MODE_HOLD
GUIDED = mavlink.ROVER_MODE_GUIDED
MODE_NAMES = {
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
