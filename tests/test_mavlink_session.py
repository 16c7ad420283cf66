"""The vehicle session's policy, message by message with explicit times (no sockets, no clock running).

A session is joined to nothing but an in-memory transport whose far end keeps what it sent, so a
test sees every byte that would have reached the vehicle. Each defect of issue 16 that lives in the
session has its test here: any ArduPilot vehicle taken for a rover, a WP_SPEED of 0 or not finite
driven without a limit, arming asked before the limits were known, an older pose replacing a newer
one, staleness judged by arrival only, no measured rate when rate requests go unanswered.
"""

from __future__ import annotations

import math

import pytest

from agvfmu.mavlink.ardupilot import GUIDED, HOLD, Setpoint
from agvfmu.mavlink.link import Link, Received, mavlink
from agvfmu.mavlink.session import SessionConfig, VehicleSession, vehicle_kind
from agvfmu.mavlink.simtime import SimClock, memory_pair
from agvfmu.mavlink.vehicle import GatewayError
from tests.helpers.loopback import through_the_wire

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ROVER = (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_GROUND_ROVER)


class Bench:
    """A session and what it sent (decoded), driven by messages handed to it with their arrival times."""

    def __init__(self, **config: object) -> None:
        self.clock = SimClock()
        near, self.far = memory_pair(self.clock, names=("session", "vehicle"))
        self.link = Link("sim:session", 1, 191, transport=near, clock=self.clock)
        self.session = VehicleSession(self.link, SessionConfig(**config))  # type: ignore[arg-type]
        self.session.start()
        self._parser = mavlink.MAVLink(None)

    def give(self, message: object, arrival: float, system: int = 1, component: int = 1) -> None:
        self.session.handle(Received(through_the_wire(message, system, component), arrival))

    def heartbeat(
        self, t: float, mode: int = GUIDED, base: int = ARMED, kind: tuple[int, int] = ROVER
    ) -> None:
        autopilot, mav_type = kind
        self.give(mavlink.MAVLink_heartbeat_message(mav_type, autopilot, base, mode, 4, 3), t)

    def param(self, name: str, value: float, t: float) -> None:
        self.give(mavlink.MAVLink_param_value_message(name.encode(), value, 9, 2, 0), t)

    def pose(
        self, stamp_ms: int, arrival: float, north: float = 0.0, east: float = 0.0, yaw: float = 0.0
    ) -> None:
        self.give(
            mavlink.MAVLink_local_position_ned_message(stamp_ms, north, east, 0.0, 0.0, 0.0, 0.0), arrival
        )
        self.give(mavlink.MAVLink_attitude_message(stamp_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0), arrival)

    def rates_granted(self, t: float) -> None:
        """Answer both stream-rate requests as accepted (one in flight at a time)."""
        for _ in range(2):
            self.session.service(t)
            self.give(
                mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 1, 191), t
            )

    def sent(self) -> list[object]:
        """Every message the session sent so far."""
        messages = []
        while True:
            data = self.far.read()
            if not data:
                return messages
            messages.extend(self._parser.parse_buffer(data) or [])

    def ready(self, t: float = 10.0) -> None:
        """A GUIDED, armed rover with known limits, granted rates and a fresh pose at ``t``."""
        self.heartbeat(t - 5.0)
        self.param("WP_SPEED", 2.0, t - 5.0)
        self.param("ATC_STR_RAT_MAX", 120.0, t - 5.0)
        self.rates_granted(t - 5.0)
        self.session.service(t - 4.9)
        self.heartbeat(t - 0.1)
        self.pose(int(t * 1000), t)


def commands(messages: list[object]) -> list[int]:
    return [m.command for m in messages if m.get_type() == "COMMAND_LONG"]  # type: ignore[attr-defined]


# -- who is commanded -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kind",
    [
        (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_QUADROTOR),
        (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_FIXED_WING),
        (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_GROUND_ROVER),
        (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_SURFACE_BOAT),
    ],
    ids=["copter", "plane", "px4-rover", "boat"],
)
def test_only_an_ardupilot_rover_is_commanded_and_the_refusal_names_what_it_is(kind):
    bench = Bench(arm=True)
    with pytest.raises(GatewayError) as refused:
        bench.heartbeat(1.0, mode=0, base=DISARMED, kind=kind)
    message = str(refused.value)
    assert vehicle_kind(*kind) in message and "not an ArduPilot Rover" in message
    assert "\n" not in message
    # with --arm, nothing that changes the vehicle ever went out: no mode, no arming, no setpoint
    for t in (1.5, 3.0, 5.0):
        bench.heartbeat(t, mode=0, base=DISARMED, kind=kind)
        with pytest.raises(GatewayError, match="not an ArduPilot Rover"):
            bench.session.service(t)
        with pytest.raises(GatewayError, match="not an ArduPilot Rover"):
            bench.session.motion_cause(t)
    bench.session.send(Setpoint(0.5, 0.0))
    kinds = {m.get_type() for m in bench.sent()}  # type: ignore[attr-defined]
    assert kinds <= {"HEARTBEAT"}, kinds


def test_a_boat_is_commanded_only_when_asked_for():
    boat = (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_SURFACE_BOAT)
    with pytest.raises(GatewayError, match="--allow-boat"):
        Bench().heartbeat(1.0, kind=boat)
    bench = Bench(allow_boat=True)
    bench.heartbeat(1.0, kind=boat)
    assert bench.session.vehicle.system == (1, 1)


# -- the limits ---------------------------------------------------------------------------------


@pytest.mark.parametrize("wp_speed", [0.0, math.nan, math.inf, -1.0])
def test_a_speed_limit_that_is_zero_or_not_finite_is_refused_before_anything_moves(wp_speed):
    bench = Bench(arm=True)
    bench.heartbeat(1.0, mode=0, base=DISARMED)
    bench.param("WP_SPEED", wp_speed, 1.1)
    bench.param("ATC_STR_RAT_MAX", 120.0, 1.1)
    with pytest.raises(GatewayError, match=r"WP_SPEED = .*--speed-max") as refused:
        bench.session.service(2.0)
    assert "\n" not in str(refused.value)
    assert mavlink.MAV_CMD_DO_SET_MODE not in commands(bench.sent())
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in commands(bench.sent())


def test_a_given_speed_limit_stands_in_for_a_vehicle_without_one_and_a_higher_one_is_lowered():
    bench = Bench(speed_max=0.8)
    bench.heartbeat(1.0)
    bench.param("WP_SPEED", 0.0, 1.1)
    bench.param("ATC_STR_RAT_MAX", 90.0, 1.1)
    assert bench.session.limits_cause(1.2) is None
    assert bench.session.limits.speed_max == 0.8
    assert bench.session.limits.yaw_rate_max == pytest.approx(math.radians(90.0))
    lowered = Bench(speed_max=5.0, yaw_rate_max=3.0)
    lowered.heartbeat(1.0)
    lowered.param("WP_SPEED", 1.5, 1.1)
    lowered.param("ATC_STR_RAT_MAX", 60.0, 1.1)
    lowered.session.limits_cause(1.2)
    assert (lowered.session.limits.speed_max, lowered.session.limits.yaw_rate_max) == pytest.approx(
        (1.5, math.radians(60.0))
    )


def test_a_turn_rate_limit_of_zero_is_refused_unless_one_is_given():
    bench = Bench()
    bench.heartbeat(1.0)
    bench.param("WP_SPEED", 2.0, 1.1)
    bench.param("ATC_STR_RAT_MAX", 0.0, 1.1)
    with pytest.raises(GatewayError, match=r"ATC_STR_RAT_MAX = 0\.0 deg/s \(no limit\).*--yaw-rate-max"):
        bench.session.motion_cause(1.2)
    given = Bench(yaw_rate_max=1.0)
    given.heartbeat(1.0)
    given.param("WP_SPEED", 2.0, 1.1)
    given.param("ATC_STR_RAT_MAX", 0.0, 1.1)
    assert given.session.limits_cause(1.2) is None and given.session.limits.yaw_rate_max == 1.0


def test_a_vehicle_that_never_answers_its_limits_is_refused_after_asking_three_times():
    bench = Bench(arm=True)
    for t in (1.0, 2.0, 3.0):
        bench.heartbeat(t - 0.5, mode=0, base=DISARMED)
        bench.session.service(t)
        assert bench.session.motion_cause(t) == "waiting for WP_SPEED"
    with pytest.raises(GatewayError, match="did not report WP_SPEED.*--speed-max"):
        bench.session.service(4.1)
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in commands(bench.sent())
    assert mavlink.MAV_CMD_DO_SET_MODE not in commands(bench.sent())


def test_guided_and_arming_are_asked_only_once_the_limits_are_known():
    bench = Bench(arm=True)
    bench.heartbeat(0.5, mode=0, base=DISARMED)
    bench.session.service(1.0)
    assert mavlink.MAV_CMD_DO_SET_MODE not in commands(bench.sent())
    bench.param("WP_SPEED", 2.0, 1.1)
    bench.param("ATC_STR_RAT_MAX", 120.0, 1.1)
    bench.session.service(2.2)
    assert mavlink.MAV_CMD_DO_SET_MODE in commands(bench.sent())


# -- poses ----------------------------------------------------------------------------------------


def test_an_older_pose_never_replaces_a_newer_one_and_is_counted():
    bench = Bench()
    bench.ready()
    poses = bench.session.poses
    newest = poses.latest
    bench.pose(9_960, 10.02, north=5.0)  # a delayed duplicate of an older instant, arriving later
    assert poses.latest is newest and poses.old == 2
    bench.pose(10_040, 10.04, north=0.01)
    assert poses.latest.stamp_ms == 10_040 and poses.latest.pose.y == pytest.approx(0.01)  # a float32 field


def test_a_pose_fresh_by_arrival_but_old_on_the_vehicles_clock_is_stale():
    bench = Bench()
    bench.ready(10.0)
    session = bench.session
    assert session.motion_cause(10.01) is None
    # every later pose comes 0.8 s late (a telemetry radio buffering): fresh by arrival, not by stamp
    for k in range(1, 5):
        bench.pose(10_000 + 40 * k, 10.8 + 0.04 * k)
    bench.heartbeat(10.9)
    now = 10.8 + 0.04 * 4 + 0.01
    assert now - session.poses.latest.arrival < 0.5
    assert session.motion_cause(now) == "pose stale"
    assert session.pose_age(now) == pytest.approx(0.81, abs=1e-6)


def test_the_vehicles_clock_comes_from_timesync_when_it_answers():
    bench = Bench()
    session = bench.session
    bench.heartbeat(1.0)
    request = session.timesync.request(2.0, bench.link.mav)
    # the vehicle booted 100 s before our clock's zero: its clock reads 102 s when ours reads 2 s
    bench.give(mavlink.MAVLink_timesync_message(int(102.0e9), request.ts1), 2.0)
    assert session.vehicle_time(2.5) == pytest.approx(102.5)
    bench.pose(102_000, 2.01)
    assert session.pose_age(2.6) == pytest.approx(0.6)


def test_a_pose_jump_is_checked_against_the_known_speed_limit():
    bench = Bench()
    bench.ready(10.0)
    bench.pose(10_040, 10.04, north=2.0)  # 2 m in 40 ms at 2 m/s: at most 1.08 m
    assert bench.session.fault is not None and bench.session.fault.startswith("pose jumped 2 m")
    assert bench.session.motion_cause(10.05) == bench.session.fault
    # and no setpoint that could move the vehicle leaves after a fault; zeros do
    bench.sent()
    bench.session.send(Setpoint(0.3, 0.0))
    bench.session.send(Setpoint(0.0, 0.0))
    out = [m for m in bench.sent() if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]  # type: ignore[attr-defined]
    assert [m.vx for m in out] == [0.0]  # type: ignore[attr-defined]


@pytest.mark.parametrize("bad", [("north", math.nan), ("east", math.inf), ("yaw", -math.inf)])
def test_a_pose_that_is_not_finite_is_a_fault_whatever_the_program(bad):
    bench = Bench()
    bench.ready(10.0)
    name, value = bad
    bench.pose(10_040, 10.04, **{name: value})
    assert bench.session.fault is not None and bench.session.fault.startswith("pose not finite")


# -- rates ----------------------------------------------------------------------------------------


def test_the_control_rate_is_the_measured_pose_rate_when_no_rate_request_is_answered():
    bench = Bench(speed_max=1.0, yaw_rate_max=1.0)
    session = bench.session
    t = 0.0
    while session.streams.pending:  # every request goes unanswered: the negotiator gives up
        bench.heartbeat(t)
        session.service(t)
        t += 0.25
    session.service(t)
    assert session.streams.accepted_rate is None
    assert session.pose_rate(t) is None  # not measured yet
    for k in range(40):  # the vehicle's own 8 Hz
        bench.pose(int(1000 * (t + k / 8)), t + k / 8)
    now = t + 39 / 8 + 0.01
    bench.heartbeat(now)
    assert session.pose_rate(now) == pytest.approx(8.0)
    assert session.motion_cause(now) != "waiting for the pose rate"


def test_a_granted_rate_is_the_control_rate():
    bench = Bench()
    bench.heartbeat(0.0)
    bench.param("WP_SPEED", 2.0, 0.0)
    bench.param("ATC_STR_RAT_MAX", 120.0, 0.0)
    bench.rates_granted(0.1)
    bench.session.service(0.2)
    assert bench.session.pose_rate(0.2) == 25.0


# -- the policy's order -------------------------------------------------------------------------------


def test_motion_is_allowed_only_for_a_fresh_pose_of_a_heard_guided_armed_rover():
    bench = Bench()
    bench.ready(10.0)
    s = bench.session
    assert s.motion_cause(10.4) is None
    assert s.motion_cause(10.5001) == "pose stale"
    bench.heartbeat(10.2, mode=HOLD)
    assert s.motion_cause(10.3) == "mode HOLD, not GUIDED"
    bench.heartbeat(10.25, base=DISARMED)
    assert s.motion_cause(10.3) == "disarmed"
    assert s.motion_cause(12.26) == "vehicle heartbeat lost"
    assert Bench().session.motion_cause(0.0) == "no vehicle"
