"""The tick decision and the fault rules, with explicit times (no sleeping); the stop causes themselves
are the vehicle session's policy (tests/test_mavlink_session.py)."""

import math

import pytest

from agvfmu.core import TrackerOutput
from agvfmu.mavlink.frames import Pose
from agvfmu.mavlink.pose import StampedPose
from agvfmu.mavlink.safety import ZERO, Action, Decision, FaultLimits, FaultWatch, decide


def test_a_cause_stops_once_engaged_and_waits_before():
    assert decide(None, engaged=False) == Decision(Action.TRACK)
    assert decide(None, engaged=True).state == "tracking"
    stop = decide("pose stale", engaged=True)
    assert stop.action is Action.STOP and stop.state == "stopped: pose stale"
    wait = decide("disarmed", engaged=False)
    assert wait.action is Action.WAIT and wait.state == "waiting: disarmed"
    assert (ZERO.v, ZERO.yaw_rate, ZERO.is_zero) == (0.0, 0.0, True)


# -- the fault rules, with explicit poses, outputs and times ------------------------------------


def stamped(x, y=0.0, theta=0.0, stamp_ms=0, arrival=0.0):
    return StampedPose(Pose(x, y, theta), stamp_ms, arrival)


def output(x_e=0.0, y_e=0.0, theta_e=0.0):
    return TrackerOutput(1.0, 1.0, 0.1, 0.0, x_e, y_e, theta_e, False)


def test_a_pose_may_move_the_speed_limit_times_dt_plus_the_margin():
    # 2 m/s for 1 s (the vehicle's stamps) plus the 1 m margin: 3 m allowed
    watch = FaultWatch()
    assert watch.pose(stamped(0.0, stamp_ms=1000, arrival=5.0), 2.0) is None
    assert watch.pose(stamped(2.9, stamp_ms=2000, arrival=5.02), 2.0) is None
    fault = watch.pose(stamped(6.0, stamp_ms=3000, arrival=5.04), 2.0)
    assert fault == "pose jumped 3.1 m in 1 s (at most 3 m at 2 m/s)"
    # the margin alone when no time passed (a repeated stamp, arrivals together): 0.9 m is allowed
    watch = FaultWatch()
    watch.pose(stamped(0.0, stamp_ms=1000, arrival=5.0), 2.0)
    assert watch.pose(stamped(0.0, 0.9, stamp_ms=1000, arrival=5.0), 2.0) is None
    assert watch.pose(stamped(0.0, 2.0, stamp_ms=1000, arrival=5.0), 2.0).startswith(
        "pose jumped 1.1 m in 0 s"
    )


def test_the_jump_rule_takes_the_longer_of_the_stamps_and_the_arrivals():
    # the link stalled 2 s (arrivals) while the stamps say 40 ms: 2 m/s * 2 s + 1 m = 5 m allowed
    watch = FaultWatch()
    watch.pose(stamped(0.0, stamp_ms=1000, arrival=5.0), 2.0)
    assert watch.pose(stamped(4.9, stamp_ms=1040, arrival=7.0), 2.0) is None
    # before the limits are known (nothing may move the vehicle) only finiteness is checked ...
    watch = FaultWatch()
    watch.pose(stamped(0.0), None)
    assert watch.pose(stamped(1000.0, stamp_ms=40), None) is None
    # ... and there is no "no limit": a jump check always has a bound
    for no_bound in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="finite and > 0"):
            FaultWatch().pose(stamped(0.0), no_bound)


@pytest.mark.parametrize("bad, name", [((math.nan, 0.0, 0.0), "x (east)"), ((0.0, math.inf, 0.0), "y (north)"),
                                       ((0.0, 0.0, -math.inf), "heading (yaw)")])  # fmt: skip
def test_a_non_finite_pose_is_a_fault_named_by_its_part(bad, name):
    assert FaultWatch().pose(stamped(*bad), 2.0).startswith(f"pose not finite: {name} = ")


def test_the_position_error_may_grow_max_error_above_its_smallest():
    watch = FaultWatch(FaultLimits(max_error=1.0))
    assert watch.tracking(0.0, output(x_e=3.0), False) is None  # a start far off is no divergence
    assert watch.tracking(0.1, output(x_e=0.5), False) is None
    assert watch.tracking(0.2, output(x_e=1.45), False) is None
    assert watch.tracking(0.3, output(x_e=1.2, y_e=0.9), False) is None  # 1.5 m: 1 m above 0.5 m
    assert watch.tracking(0.4, output(x_e=1.2, y_e=1.0), False) == (
        "position error 1.56 m: diverging (max error 1 m)"
    )


def test_the_heading_rule_acts_only_after_convergence():
    watch = FaultWatch(FaultLimits(converged_error=0.25, converged_time=2.0, heading_error_max=1.0))
    # turning round at the start: a large heading error, the position error small, not yet converged
    for k in range(20):
        assert watch.tracking(0.1 * k, output(x_e=0.1, theta_e=2.5), False) is None
    assert not watch.converged
    assert watch.tracking(2.0, output(x_e=0.1), False) is None and watch.converged
    assert watch.tracking(2.1, output(x_e=0.1, theta_e=-1.2), False) == (
        "heading error -1.2 rad after convergence (max 1 rad)"
    )


def test_convergence_needs_the_error_inside_the_whole_time():
    watch = FaultWatch(FaultLimits(converged_error=0.25, converged_time=2.0))
    watch.tracking(0.0, output(x_e=0.1), False)
    watch.tracking(1.5, output(x_e=0.3), False)  # out again: the clock starts over
    watch.tracking(1.6, output(x_e=0.1), False)
    watch.tracking(3.5, output(x_e=0.1), False)
    assert not watch.converged
    watch.tracking(3.6, output(x_e=0.1), False)
    assert watch.converged


def test_commands_pinned_longer_than_the_pinned_time_end_the_run_and_a_pause_resets_it():
    watch = FaultWatch(FaultLimits(pinned_time=1.0))
    for k in range(11):
        assert watch.tracking(0.1 * k, output(), True) is None  # 1.0 s: not longer
    watch.paused()  # a stop cause: tracking paused
    for k in range(11):
        assert watch.tracking(2.0 + 0.1 * k, output(), True) is None
    assert watch.tracking(3.05, output(), False) is None  # one tick off its limits: reset too
    for k in range(10):
        assert watch.tracking(3.1 + 0.1 * k, output(), True) is None
    assert watch.tracking(4.2, output(), True) == "commands pinned at their limits for 1.10 s (max 1 s)"
