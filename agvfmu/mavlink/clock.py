"""Time for the MAVLink programs: where it is read and waited on, and the gateway's two clocks.

:class:`Clock` is what the gateway, identify and the simulated rover read time from, sleep on and
wait for input with: :data:`WALL` (``time.monotonic``, ``time.sleep``, ``select``) on a real link,
or a :class:`~.simtime.SimClock` in simulated time. Nothing in those programs reads the time
any other way.

The gateway's two clocks: when a setpoint goes out, and what reference time a pose is at.

:class:`ControlClock` paces the control loop in slots ``t_k = t_grid + k / rate`` on
``time.monotonic()`` (time counted, never accumulated). Each slot gets one setpoint: as soon
as a fresh pose arrives in it (a *pose-triggered* tick, so the pose-to-setpoint latency is the
computation's, not the period's), or at its end from the last pose when none came (a
*watchdog* tick, which is how staleness, heartbeat loss and mode changes are acted on even
when nothing arrives).

The re-alignment rule: the grid is put so that poses land mid-slot (at engagement, and again
whenever the pose stream's phase has slid against the slots). A fresh pose in a slot that was
already served by a watchdog tick or by a pose that arrived in an earlier slot means the
phase slid; waiting for the next slot would delay every following setpoint by up to a period,
so the grid is moved to put this pose mid-slot and the pose is served at once.

:class:`ReferenceClock` maps pose arrival times to the reference's time: it runs with the
poses while tracking, holds while stopped, and re-anchors on resuming so the reference does
not jump over the time spent stopped.
"""

from __future__ import annotations

import math
import select
import time
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["Clock", "WallClock", "WALL", "Tick", "ControlClock", "ReferenceClock"]


class Clock(Protocol):
    """Time in s, a sleep, and a wait for input on a transport."""

    def monotonic(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def wait(self, waitable: Any, timeout: float) -> bool:
        """Wait up to ``timeout`` s for input on ``waitable`` (a transport); True when some is there."""
        ...


class WallClock:
    """The real clock: ``time.monotonic``, ``time.sleep`` and ``select`` on the transport's file."""

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))

    def wait(self, waitable: Any, timeout: float) -> bool:
        try:
            readable, _, _ = select.select([waitable.fileno()], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return False
        return bool(readable)


WALL = WallClock()
"""The wall clock every program uses unless given another."""


@dataclass(frozen=True)
class Tick:
    """One control tick: the slot it serves and whether a fresh pose triggered it."""

    slot: int
    pose_triggered: bool


class ControlClock:
    """Control slots of ``1 / rate`` s on the monotonic clock.

    Parameters
    ----------
    rate : float
        Hz, one setpoint per slot.
    """

    def __init__(self, rate: float) -> None:
        if not (math.isfinite(rate) and rate > 0.0):
            raise ValueError(f"rate must be > 0, got {rate!r}")
        self.rate = rate
        self.period = 1.0 / rate
        self.grid = 0.0
        """monotonic s of slot 0's start."""
        self.served = -1
        """The latest slot that got its setpoint."""
        self._served_by_arrival = False  # ...from a pose that arrived within that slot

    def start(self, now: float) -> None:
        """Slots from ``now`` (monotonic s) on, none served."""
        self.grid, self.served, self._served_by_arrival = now, -1, False

    def slot_at(self, t: float) -> int:
        """Index of the slot that time ``t`` (s) falls in.

        A time that :meth:`deadline` names as a slot's start is in that slot, whatever the rounding
        of ``grid + k * period`` (without the tolerance, a loop woken at a deadline could find itself
        still in the slot before and wait for the same deadline again).
        """
        return math.floor((t - self.grid) * self.rate + 1e-9)

    def deadline(self, fresh: bool) -> float:
        """monotonic s by which the loop must look again: the end of the slot a tick is due in."""
        return self.grid + (self.served + (1 if fresh else 2)) * self.period

    def take(self, now: float, fresh_pose_time: float | None) -> Tick | None:
        """The tick due at ``now`` (then counted as served), or None.

        ``fresh_pose_time`` is the arrival (monotonic s) of a pose no tick has used yet, or None.
        """
        slot = self.slot_at(now)
        if fresh_pose_time is not None:
            if slot <= self.served and self._served_by_arrival:
                return None  # this slot had its pose-triggered setpoint: the next slot's turn
            if slot <= self.served:  # the phase slid: put poses mid-slot again
                self.grid = fresh_pose_time - 0.5 * self.period
                slot = self.slot_at(now)
            self._serve(slot, fresh_pose_time >= self.grid + slot * self.period)
            return Tick(slot, True)
        if slot > self.served + 1:
            self._serve(slot - 1, False)
            return Tick(slot - 1, False)
        return None

    def _serve(self, slot: int, by_arrival: bool) -> None:
        self.served, self._served_by_arrival = slot, by_arrival

    def align(self, pose_time: float, now: float) -> None:
        """Put ``pose_time`` mid-slot and count the slot of ``now`` (monotonic s) as served by it."""
        self.grid = pose_time - 0.5 * self.period
        self._serve(self.slot_at(now), True)


class ReferenceClock:
    """The reference's time (s) of a pose, held while not tracking and re-anchored on resuming."""

    def __init__(self) -> None:
        self.time = 0.0
        """The reference time of the latest tracked pose, s."""
        self.tracking = False
        self._anchor = 0.0  # monotonic s at which the reference's time would be 0

    def track(self, pose_time: float) -> float:
        """The reference time (s) for a pose that arrived at ``pose_time`` (monotonic s)."""
        if not self.tracking:
            self._anchor = pose_time - self.time  # go on from where it stopped
            self.tracking = True
        self.time = pose_time - self._anchor
        return self.time

    def hold(self) -> None:
        """Tracking stopped: the reference's time stays where it was until :meth:`track` again."""
        self.tracking = False
