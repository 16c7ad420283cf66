"""The one place MAVLink's NED frame meets the tracker's frame (x east, y north, CCW headings).

MAVLink LOCAL_POSITION_NED has x north, y east, z down; ATTITUDE.yaw is clockwise from north
and yawspeed clockwise positive. The tracker's world frame has X east, Y north and headings
counter-clockwise from +X. So ``X = y_ned``, ``Y = x_ned``, ``theta = pi/2 - yaw``,
``omega = -yawspeed``, and a counter-clockwise omega goes out as ``yaw_rate = -omega``.

The gateway converts incoming poses with :func:`pose_from_ned` and outgoing yaw rates with
:func:`yaw_rate_from_omega`; the simulated rover uses the inverses. Nothing else converts.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ..core import wrap_angle

__all__ = [
    "Pose",
    "NedPose",
    "pose_from_ned",
    "ned_from_pose",
    "yaw_rate_from_omega",
    "omega_from_yaw_rate",
    "yawspeed_from_omega",
    "omega_from_yawspeed",
    "ned_velocity",
    "speed_from_ned_velocity",
]

_HALF_PI = 0.5 * math.pi


class Pose(NamedTuple):
    """Pose in the tracker's frame: x east (m), y north (m), theta CCW from east (rad)."""

    x: float
    y: float
    theta: float


class NedPose(NamedTuple):
    """Pose in MAVLink's local NED frame: north (m), east (m), yaw CW from north (rad)."""

    north: float
    east: float
    yaw: float


def pose_from_ned(north_m: float, east_m: float, yaw_rad: float) -> Pose:
    """Tracker pose from LOCAL_POSITION_NED x, y and ATTITUDE.yaw; theta in (-pi, pi]."""
    return Pose(east_m, north_m, wrap_angle(_HALF_PI - yaw_rad))


def ned_from_pose(x_m: float, y_m: float, theta_rad: float) -> NedPose:
    """LOCAL_POSITION_NED x, y and ATTITUDE.yaw (in (-pi, pi]) of a tracker pose."""
    return NedPose(y_m, x_m, wrap_angle(_HALF_PI - theta_rad))


def yawspeed_from_omega(omega_rad_s: float) -> float:
    """ATTITUDE.yawspeed (CW positive) of a tracker yaw rate (CCW positive)."""
    return -omega_rad_s


def omega_from_yawspeed(yawspeed_rad_s: float) -> float:
    """Tracker yaw rate (CCW positive) of an ATTITUDE.yawspeed (CW positive)."""
    return -yawspeed_rad_s


def yaw_rate_from_omega(omega_rad_s: float) -> float:
    """SET_POSITION_TARGET_LOCAL_NED.yaw_rate (CW positive) for a tracker yaw rate (CCW positive)."""
    return -omega_rad_s


def omega_from_yaw_rate(yaw_rate_rad_s: float) -> float:
    """Tracker yaw rate (CCW positive) asked for by a setpoint's yaw_rate (CW positive)."""
    return -yaw_rate_rad_s


def ned_velocity(v_m_s: float, theta_rad: float) -> tuple[float, float]:
    """LOCAL_POSITION_NED vx (north), vy (east) of forward speed v along heading theta."""
    return v_m_s * math.sin(theta_rad), v_m_s * math.cos(theta_rad)


def speed_from_ned_velocity(vn_m_s: float, ve_m_s: float, theta_rad: float) -> float:
    """Forward speed (m/s, negative in reverse) of a LOCAL_POSITION_NED vx, vy at heading theta.

    The velocity's component along the heading: the inverse of :func:`ned_velocity` for a
    vehicle that does not slip sideways.
    """
    return vn_m_s * math.sin(theta_rad) + ve_m_s * math.cos(theta_rad)
