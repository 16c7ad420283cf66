"""The pose stream: LOCAL_POSITION_NED and ATTITUDE of one instant paired into one pose.

ArduPilot sends the two messages of one estimate in the same loop with the same
``time_boot_ms``; the pose is complete only when both of one instant are in. Its time is the
arrival of the later of the two (``time.monotonic()``, s), which is what its age, the control
slots and the reference's clock are counted from.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from .frames import Pose, pose_from_ned

__all__ = ["PAIRING_MS", "StampedPose", "PoseAssembler"]

PAIRING_MS = 5
"""Largest time_boot_ms difference (ms) of a LOCAL_POSITION_NED and an ATTITUDE of one pose."""


@dataclass(frozen=True)
class StampedPose:
    """A pose in the tracker's frame, its vehicle time stamp (ms) and its arrival (monotonic s)."""

    pose: Pose
    stamp_ms: int
    arrival: float


@dataclass(frozen=True)
class _Position:
    stamp_ms: int
    arrival: float
    north: float
    east: float


@dataclass(frozen=True)
class _Attitude:
    stamp_ms: int
    arrival: float
    yaw: float


class PoseAssembler:
    """Pairs positions and attitudes into poses and says how fresh the latest one is.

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
        self._position: _Position | None = None
        self._attitude: _Attitude | None = None
        self._fresh = False
        self._arrivals: collections.deque[float] = collections.deque(maxlen=256)

    def position(self, time_boot_ms: int, north_m: float, east_m: float, arrival: float) -> bool:
        """A LOCAL_POSITION_NED (x north, y east, m) read at ``arrival``; True when it completed a pose."""
        self._position = _Position(int(time_boot_ms), arrival, north_m, east_m)
        return self._pair()

    def attitude(self, time_boot_ms: int, yaw_rad: float, arrival: float) -> bool:
        """An ATTITUDE (yaw clockwise from north, rad) read at ``arrival``; True when it completed a pose."""
        self._attitude = _Attitude(int(time_boot_ms), arrival, yaw_rad)
        return self._pair()

    def _pair(self) -> bool:
        pos, att = self._position, self._attitude
        if pos is None or att is None or abs(pos.stamp_ms - att.stamp_ms) > self.pairing_ms:
            return False
        stamp = max(pos.stamp_ms, att.stamp_ms)
        if self.latest is not None and stamp == self.latest.stamp_ms:
            return False  # the same instant again (a repeated half): not a new pose
        arrival = max(pos.arrival, att.arrival)
        self.latest = StampedPose(pose_from_ned(pos.north, pos.east, att.yaw), stamp, arrival)
        self._arrivals.append(arrival)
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
        """Arrival of the latest pose, monotonic s (-inf before the first)."""
        return self.latest.arrival if self.latest is not None else -math.inf

    def age(self, now: float) -> float:
        """s since the latest pose arrived (inf before the first)."""
        return now - self.time

    def rate(self, now: float) -> float:
        """Poses that arrived in the last ``rate_window`` s, per second."""
        return sum(1 for t in self._arrivals if now - t <= self.rate_window) / self.rate_window
