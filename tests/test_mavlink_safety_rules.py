"""The stop-cause rules, the tick decision and the fault rules, with explicit times (no sleeping)."""

import math

import pytest

from agvfmu.core import TrackerOutput
from agvfmu.mavlink.ardupilot import GUIDED, HOLD
from agvfmu.mavlink.frames import Pose
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.pose import StampedPose
from agvfmu.mavlink.safety import ZERO, Action, Decision, FaultLimits, FaultWatch, SafetyRules, decide
from agvfmu.mavlink.vehicle import VehicleTracker
from tests.helpers.loopback import through_the_wire

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
RULES = SafetyRules(pose_stale=0.5, heartbeat_timeout=2.0)


def vehicle_at(mode=GUIDED, base_mode=ARMED, heard=10.0):
    vehicle = VehicleTracker(0.0, "test")
    vehicle.identify((1, 1), mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_GROUND_ROVER, heard)
    beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GROUND_ROVER, 3, base_mode, mode, 4, 3)
    vehicle.handle(through_the_wire(beat), heard)
    return vehicle


def test_tracking_is_allowed_only_with_a_fresh_pose_from_a_heard_guided_armed_vehicle():
    assert RULES.stop_cause(10.4, vehicle_at(), pose_time=10.0) is None
    assert RULES.stop_cause(10.5, vehicle_at(), pose_time=10.0) is None  # exactly the limit
    assert RULES.stop_cause(10.5001, vehicle_at(), pose_time=10.0) == "pose stale"
    assert RULES.stop_cause(12.0, vehicle_at(), pose_time=11.9) is None
    assert RULES.stop_cause(12.0001, vehicle_at(), pose_time=11.9) == "vehicle heartbeat lost"
    assert RULES.stop_cause(10.1, vehicle_at(), pose_time=None) == "no pose yet"
    assert RULES.stop_cause(10.1, vehicle_at(mode=HOLD), pose_time=10.0) == "mode HOLD, not GUIDED"
    disarmed = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert RULES.stop_cause(10.1, vehicle_at(base_mode=disarmed), pose_time=10.0) == "disarmed"
    assert RULES.stop_cause(10.1, VehicleTracker(0.0, "test"), pose_time=10.0) == "no vehicle"


def test_the_first_cause_in_order_is_said():
    # heartbeat lost and pose stale and HOLD at once: the heartbeat is said first
    assert RULES.stop_cause(20.0, vehicle_at(mode=HOLD), pose_time=10.0) == "vehicle heartbeat lost"
    assert RULES.stop_cause(11.0, vehicle_at(mode=HOLD), pose_time=10.0) == "pose stale"


def test_a_cause_stops_once_engaged_and_waits_before():
    assert decide(None, engaged=False) == Decision(Action.TRACK)
    assert decide(None, engaged=True).state == "tracking"
    stop = decide("pose stale", engaged=True)
    assert stop.action is Action.STOP and stop.state == "stopped: pose stale"
    wait = decide("disarmed", engaged=False)
    assert wait.action is Action.WAIT and wait.state == "waiting: disarmed"
    assert (ZERO.v, ZERO.yaw_rate, ZERO.is_zero) == (0.0, 0.0, True)


@pytest.mark.parametrize("name", ["pose_stale", "heartbeat_timeout"])
def test_limits_must_be_positive(name):
    with pytest.raises(ValueError, match=name):
        SafetyRules(**{name: 0.0})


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
    # no speed limit known: no jump check at all
    watch = FaultWatch()
    watch.pose(stamped(0.0), 0.0)
    assert watch.pose(stamped(1000.0), 0.0) is None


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
