"""The stop-cause rules and the tick decision, with explicit times (no sleeping)."""

import pytest

from agvfmu.mavlink.ardupilot import GUIDED, HOLD
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.safety import ZERO, Action, Decision, SafetyRules, decide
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
