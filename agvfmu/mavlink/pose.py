"""The pose stream: LOCAL_POSITION_NED and ATTITUDE of one instant paired into one pose, in order.

ArduPilot sends the two messages of one estimate in the same loop with the same
``time_boot_ms``; the pose is complete only when both halves of one instant are in. Poses are
ordered by that stamp, never by arrival: a half older than the newest pose (a delayed duplicate,
the same message over a second route) is dropped and counted, so an older pose never replaces a
newer one. A pose's time is the arrival of the later of its two halves (the session's clock, s),
which is what its age, the control slots and the reference's clock are counted from; its stamp is
what its age on the vehicle's own clock is counted from.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from .frames import Pose, omega_from_yawspeed, pose_from_ned, speed_from_ned_velocity

__all__ = ["PAIRING_MS", "StampedPose", "PoseAssembler"]

PAIRING_MS = 5
"""Largest time_boot_ms difference (ms) of a LOCAL_POSITION_NED and an ATTITUDE of one pose."""

_HALVES_KEPT = 8  # unpaired halves kept per kind (the newest)


@dataclass(frozen=True)
class StampedPose:
    """A pose in the tracker's frame, its vehicle time stamp (ms), its arrival (s), and the vehicle's
    own forward speed (m/s, from the NED velocity) and yaw rate (rad/s, CCW) as it reported them."""

    pose: Pose
    stamp_ms: int
    arrival: float
    v: float = math.nan
    omega: float = math.nan


@dataclass(frozen=True)
class _Position:
    stamp_ms: int
    arrival: float
    north: float
    east: float
    vn: float
    ve: float


@dataclass(frozen=True)
class _Attitude:
    stamp_ms: int
    arrival: float
    yaw: float
    yawspeed: float


class PoseAssembler:
    """Pairs positions and attitudes into poses in stamp order and says how fresh the latest one is.

    Parameters
    ----------
    pairing_ms : int
        Largest time-stamp difference (ms) of the two halves of one pose.
    rate_window : float
        s over which :meth:`rate` counts poses.
    """

    def __init__(self, pairing_ms: int = PAIRING_MS, rate_window: float = 1.0) -> None:
        self.pairing_ms = pairing_ms
        self.rate_window = rate_window
        self.latest: StampedPose | None = None
        """The newest complete pose (None before the first)."""
        self.old = 0
        """Halves dropped because a pose at least as new was already complete."""
        self._positions: collections.deque[_Position] = collections.deque(maxlen=_HALVES_KEPT)
        self._attitudes: collections.deque[_Attitude] = collections.deque(maxlen=_HALVES_KEPT)
        self._fresh = False
        self.arrivals: collections.deque[float] = collections.deque(maxlen=256)
        """Arrival times of the latest poses, s."""

    def _is_old(self, stamp_ms: int) -> bool:
        if self.latest is not None and stamp_ms <= self.latest.stamp_ms:
            self.old += 1
            return True
        return False

    def position(
        self, time_boot_ms: int, north_m: float, east_m: float, arrival: float, vn: float = math.nan,
        ve: float = math.nan,
    ) -> bool:  # fmt: skip
        """A LOCAL_POSITION_NED (x north, y east, m; vx, vy m/s) at ``arrival``; True: a pose."""
        stamp = int(time_boot_ms)
        if self._is_old(stamp):
            return False
        half = _Position(stamp, arrival, north_m, east_m, vn, ve)
        for att in reversed(self._attitudes):
            if abs(att.stamp_ms - stamp) <= self.pairing_ms:
                return self._complete(half, att)
        self._positions.append(half)
        return False

    def attitude(self, time_boot_ms: int, yaw_rad: float, arrival: float, yawspeed: float = math.nan) -> bool:
        """An ATTITUDE (yaw CW from north, rad; yawspeed rad/s) at ``arrival``; True: a pose."""
        stamp = int(time_boot_ms)
        if self._is_old(stamp):
            return False
        half = _Attitude(stamp, arrival, yaw_rad, yawspeed)
        for pos in reversed(self._positions):
            if abs(pos.stamp_ms - stamp) <= self.pairing_ms:
                return self._complete(pos, half)
        self._attitudes.append(half)
        return False

    def _complete(self, pos: _Position, att: _Attitude) -> bool:
        stamp = max(pos.stamp_ms, att.stamp_ms)
        arrival = max(pos.arrival, att.arrival)
        pose = pose_from_ned(pos.north, pos.east, att.yaw)
        v = speed_from_ned_velocity(pos.vn, pos.ve, pose.theta)
        self.latest = StampedPose(pose, stamp, arrival, v, omega_from_yawspeed(att.yawspeed))
        # halves of this instant or older can no longer make a newer pose
        for halves in (self._positions, self._attitudes):
            kept = [h for h in halves if h.stamp_ms > stamp]
            halves.clear()
            halves.extend(kept)  # type: ignore[arg-type]
        self.arrivals.append(arrival)
        self._fresh = True
        return True

    @property
    def fresh(self) -> StampedPose | None:
        """The latest pose if no control tick has used it yet (see :meth:`consume`), else None."""
        return self.latest if self._fresh else None

    def consume(self) -> None:
        """A control tick ran: the latest pose is no longer fresh."""
        self._fresh = False

    @property
    def time(self) -> float:
        """Arrival of the latest pose, s (-inf before the first)."""
        return self.latest.arrival if self.latest is not None else -math.inf

    def age(self, now: float) -> float:
        """s since the latest pose arrived (inf before the first)."""
        return now - self.time

    def rate(self, now: float) -> float:
        """Poses that arrived in the last ``rate_window`` s, per second."""
        return sum(1 for t in self.arrivals if now - t <= self.rate_window) / self.rate_window
