"""The control clock and the reference clock, driven with explicit times (no sleeping)."""

import bisect
import math

import pytest

from agvfmu.mavlink.clock import ControlClock, ReferenceClock, Tick


def test_watchdog_serves_a_slot_at_its_end_when_no_pose_came():
    clock = ControlClock(10.0)
    clock.start(100.0)
    assert clock.deadline(False) == pytest.approx(100.1)
    assert clock.take(100.05, None) is None
    assert clock.take(100.0999, None) is None
    assert clock.take(100.1001, None) == Tick(0, False)  # slot 0 ended without a pose
    assert clock.take(100.15, None) is None
    assert clock.deadline(False) == pytest.approx(100.2)
    assert clock.take(100.2001, None) == Tick(1, False)


def test_a_fresh_pose_is_served_at_once_and_one_setpoint_per_slot():
    clock = ControlClock(10.0)
    clock.start(0.0)
    assert clock.take(0.23, 0.23) == Tick(2, True)
    # a second pose in the same slot waits for the next slot (one setpoint per slot)
    assert clock.take(0.27, 0.27) is None
    assert clock.deadline(True) == pytest.approx(0.3)
    assert clock.take(0.3001, 0.27) == Tick(3, True)


def test_a_pose_in_a_slot_already_served_by_a_late_pose_realigns_the_grid():
    clock = ControlClock(10.0)
    clock.start(0.0)
    clock.take(0.27, 0.27)  # slot 2, from a pose of slot 2
    clock.take(0.28, 0.28)  # waits
    assert clock.take(0.30, 0.28) == Tick(3, True)  # slot 3, from a pose of slot 2: late
    # the next pose falls in slot 3 too: the phase slid; it is served now, mid-slot of a new grid
    tick = clock.take(0.33, 0.33)
    assert tick is not None and tick.pose_triggered
    assert clock.grid == pytest.approx(0.33 - 0.05)
    # the following pose, one period on, lands mid-slot and is served at its arrival
    assert clock.take(0.43, 0.43) == Tick(tick.slot + 1, True)


def test_a_pose_after_a_watchdog_tick_in_the_same_slot_realigns():
    clock = ControlClock(10.0)
    clock.start(0.0)
    assert clock.take(0.1001, None) == Tick(0, False)
    assert clock.take(0.15, None) is None
    # slot 1 has not been served; a pose there is simply served
    assert clock.take(0.16, 0.16) == Tick(1, True)
    assert clock.take(0.3001, None) == Tick(2, False)  # watchdog for slot 2, at slot 3's start
    # a pose in slot 3, which a watchdog tick did not serve: served at once
    assert clock.take(0.31, 0.31) == Tick(3, True)


def test_align_puts_the_engaging_pose_mid_slot():
    clock = ControlClock(25.0)
    clock.start(0.0)
    clock.align(10.0, 10.001)
    assert clock.grid == pytest.approx(10.0 - 0.02)
    assert clock.served == 0
    assert clock.take(10.01, 10.005) is None  # that slot was served by the engaging pose
    assert clock.take(10.04, 10.04) == Tick(1, True)


def simulate(clock, arrivals, end):
    """The gateway's loop over pose arrival times: returns the ticks with their times."""
    ticks = []
    pending = list(arrivals)
    fresh = None
    now = 0.0
    clock.start(0.0)
    while now < end:
        now = min(clock.deadline(fresh is not None) + 1e-9, pending[0] if pending else math.inf)
        if pending and now >= pending[0]:
            fresh = pending.pop(0)
        tick = clock.take(now, fresh)
        if tick is not None:
            ticks.append((now, tick))
            fresh = None
    return ticks


def lateness(ticks, arrivals):
    """s from each pose's arrival to the first tick at or after it."""
    times = sorted(t for t, _ in ticks)
    return [times[bisect.bisect_left(times, a)] - a for a in arrivals if a <= times[-1]]


@pytest.mark.parametrize("phase", [0.001, 0.013, 0.031])
@pytest.mark.parametrize("pose_period", [0.04, 0.0402])
def test_every_pose_of_a_stream_at_the_control_rate_is_served_at_its_arrival(pose_period, phase):
    # a pose stream at the control rate, or slightly slower so its phase slides against the
    # slots: the realignment keeps serving each pose when it arrives, never a period late
    arrivals = [phase + k * pose_period for k in range(500)]
    ticks = simulate(ControlClock(25.0), arrivals, arrivals[-1])
    late = [d for d in lateness(ticks, arrivals) if d > 0.0]
    assert not late, f"{len(late)} of {len(arrivals)} poses waited, up to {max(late) * 1e3:.1f} ms"


def test_a_slightly_faster_pose_stream_waits_only_at_the_rare_slot_with_two_poses():
    arrivals = [0.013 + k * 0.0398 for k in range(500)]
    delays = lateness(simulate(ControlClock(25.0), arrivals, arrivals[-1]), arrivals)
    assert max(delays) <= 0.0005  # the phase slides 0.2 ms a pose
    assert sum(d > 0.0 for d in delays) <= 0.02 * len(arrivals)


def test_a_pose_stream_twice_the_control_rate_is_not_served_pose_by_pose():
    arrivals = [0.007 + k * 0.02 for k in range(500)]
    ticks = simulate(ControlClock(25.0), arrivals, arrivals[-1])
    slots = (arrivals[-1] - arrivals[0]) * 25.0
    # a setpoint every slot, a second pose in a slot waits (the realignments add some ticks)
    assert slots <= len(ticks) <= 0.6 * len(arrivals)
    assert max(lateness(ticks, arrivals)) <= 0.04 + 1e-9  # no pose waits more than a period


def test_reference_clock_runs_with_the_poses_holds_and_resumes_without_a_jump():
    ref = ReferenceClock()
    assert ref.track(50.0) == 0.0
    assert ref.track(50.5) == pytest.approx(0.5)
    ref.hold()
    assert not ref.tracking and ref.time == pytest.approx(0.5)
    # stopped for 10 s: the reference resumes where it stopped, not 10 s on
    assert ref.track(60.5) == pytest.approx(0.5)
    assert ref.track(60.7) == pytest.approx(0.7)


@pytest.mark.parametrize("rate", [25.0, 40.0, 50.0, 10.0 / 3.0])
def test_a_loop_woken_at_a_deadline_finds_its_tick_whatever_the_rounding(rate):
    """Waking at exactly deadline() must give the tick it names (no wait for the same deadline again):
    grid + k * period rounds, and without the slot's tolerance ~1 in 20 such wakes found the slot
    before (a busy wait on the wall clock, a livelock in simulated time)."""
    for grid in [i * 0.0137 + 0.001 for i in range(60)]:
        clock = ControlClock(rate)
        clock.start(grid)
        for _ in range(200):
            wake = clock.deadline(False)
            tick = clock.take(wake, None)
            assert tick is not None, (grid, wake)
            assert clock.deadline(False) > wake
