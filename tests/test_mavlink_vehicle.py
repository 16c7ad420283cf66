"""The vehicle tracker: identity, heartbeat state, texts, WP_SPEED and the arming requests,
driven with messages that went through a MAVLink 2 encoder and parser, and explicit times."""

import logging

import pytest

from agvfmu.mavlink.ardupilot import GUIDED, HOLD, MANUAL
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.vehicle import GatewayError, OnExit, VehicleTracker
from tests.helpers.loopback import through_the_wire

ROVER = (1, 1)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def heartbeat(mode=MANUAL, base_mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, kind=None, autopilot=None):
    return through_the_wire(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GROUND_ROVER if kind is None else kind,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if autopilot is None else autopilot,
            base_mode, mode, mavlink.MAV_STATE_ACTIVE, 3,
        )
    )  # fmt: skip


def identified(**options):
    vehicle = VehicleTracker(0.0, "udpin:test", **options)
    assert vehicle.identify(ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_GROUND_ROVER, 1.0)
    return vehicle


@pytest.mark.parametrize(
    "kind, autopilot",
    [
        (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID),
        (mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_INVALID),
        (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),
        (mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),
        (mavlink.MAV_TYPE_ADSB, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),
    ],
)
def test_a_ground_station_or_peripheral_is_not_taken_for_the_vehicle(kind, autopilot):
    vehicle = VehicleTracker(0.0, "udpin:test")
    assert not vehicle.identify((255, 190), autopilot, kind, 1.0)
    assert vehicle.system is None


def test_the_first_vehicle_heard_is_the_vehicle_and_stays_it():
    vehicle = identified()
    assert vehicle.system == ROVER
    assert not vehicle.identify(
        (2, 1), mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_GROUND_ROVER, 2.0
    )
    assert vehicle.system == ROVER


def test_heartbeats_give_mode_armed_and_the_time_heard():
    vehicle = identified()
    assert vehicle.mode is None and not vehicle.armed and vehicle.heartbeat_age(1.0) == float("inf")
    vehicle.handle(heartbeat(GUIDED, ARMED), 2.5)
    assert (vehicle.mode, vehicle.armed, vehicle.guided_and_armed) == (GUIDED, True, True)
    assert vehicle.heartbeat_age(3.0) == pytest.approx(0.5)
    vehicle.handle(heartbeat(HOLD, ARMED), 3.5)
    assert vehicle.mode == HOLD and not vehicle.guided_and_armed
    vehicle.handle(heartbeat(GUIDED), 4.5)
    assert not vehicle.armed and not vehicle.guided_and_armed


def test_statustext_chunks_are_joined_and_wp_speed_read(caplog):
    caplog.set_level(logging.INFO, logger="agvfmu")
    vehicle = identified()
    text = "PreArm: " + "x" * 70  # 78 characters: two chunks of one id
    data = text.encode()
    first = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, data[:50], 7, 0)
    vehicle.handle(through_the_wire(first), 1.0)
    assert vehicle.last_text == ""  # incomplete
    second = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, data[50:], 7, 1)
    vehicle.handle(through_the_wire(second), 1.0)
    assert vehicle.last_text == text
    assert any(
        r.levelno == logging.WARNING and r.getMessage() == f"vehicle says: {text}" for r in caplog.records
    )
    vehicle.handle(through_the_wire(mavlink.MAVLink_statustext_message(6, b"Throttle armed", 0, 0)), 1.0)
    assert vehicle.last_text == "Throttle armed"
    param = mavlink.MAVLink_param_value_message(b"WP_SPEED", 1.5, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)
    vehicle.handle(through_the_wire(param), 1.0)
    assert vehicle.wp_speed == 1.5


def kinds(messages):
    return [
        m.get_type() if m.get_type() != "COMMAND_LONG" else (m.command, m.param1, m.param2) for m in messages
    ]


def test_arming_asks_for_guided_then_arming_once_a_second_and_stops_when_done():
    vehicle = identified(arm=True)
    set_guided = (
        mavlink.MAV_CMD_DO_SET_MODE,
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
        float(GUIDED),
    )
    arm = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
    params = ["PARAM_REQUEST_READ", "PARAM_REQUEST_READ"]  # WP_SPEED and ATC_STR_RAT_MAX
    assert kinds(vehicle.poll(1.0)) == [*params, set_guided]
    assert all(m.target_system == 1 and m.target_component == 1 for m in vehicle.poll(2.0))
    assert vehicle.poll(2.5) == []
    vehicle.handle(heartbeat(GUIDED), 2.6)
    assert kinds(vehicle.poll(3.0)) == [*params, arm]  # the third and last parameter requests
    assert vehicle.poll(3.5) == []
    assert kinds(vehicle.poll(4.0)) == [arm]
    vehicle.handle(heartbeat(GUIDED, ARMED), 4.2)
    assert vehicle.poll(5.0) == [] and vehicle.poll(10.0) == []


def test_no_arming_requests_without_arm_or_once_engaged():
    params = ["PARAM_REQUEST_READ", "PARAM_REQUEST_READ"]
    assert kinds(identified().poll(1.0)) == params
    assert kinds(identified(arm=True).poll(1.0, prepare=False)) == params


def test_timeouts():
    with pytest.raises(GatewayError, match="no HEARTBEAT from a vehicle on udpin:test within 10 s"):
        VehicleTracker(0.0, "udpin:test").poll(10.01)
    assert VehicleTracker(0.0, "udpin:test").poll(9.99) == []
    vehicle = identified(arm=True, arm_timeout=30.0)  # heard at 1 s
    vehicle.poll(30.9)
    vehicle.handle(
        through_the_wire(mavlink.MAVLink_statustext_message(2, b"PreArm: EKF3 waiting", 0, 0)), 5.0
    )
    with pytest.raises(GatewayError, match=r"within 30 s \(it said: PreArm: EKF3 waiting\)"):
        vehicle.poll(31.01)
    identified(arm=True, arm_timeout=30.0).poll(31.01, prepare=False)  # engaged: no arm timeout


def text(words, severity=mavlink.MAV_SEVERITY_CRITICAL, chunk_id=0, seq=0):
    return through_the_wire(mavlink.MAVLink_statustext_message(severity, words.encode(), chunk_id, seq))


def refused_arm(vehicle, at):
    assert kinds(vehicle.poll(at - 1.0))[-1][0] == mavlink.MAV_CMD_DO_SET_MODE  # GUIDED first
    vehicle.handle(heartbeat(GUIDED), at - 0.9)
    assert kinds(vehicle.poll(at))[-1] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)  # then arming
    ack = mavlink.MAVLink_command_ack_message(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_FAILED, 0, 0, 1, 191
    )
    vehicle.handle(through_the_wire(ack), at)


def test_a_refused_arm_is_reported_with_the_reason_that_follows_its_ack(caplog):
    # ArduPilot acknowledges the refusal first and says why just after; what it said before
    # (here the EKF's start-up line, as on the real vehicle) is not the reason
    caplog.set_level(logging.INFO, logger="agvfmu")
    vehicle = identified(arm=True)
    vehicle.handle(text("EKF3 IMU1 initialised", mavlink.MAV_SEVERITY_INFO), 1.5)
    refused_arm(vehicle, 3.0)
    assert vehicle.refusal == ""  # waiting for the reason
    vehicle.handle(text("Arm: Throttle too high"), 3.05)
    assert vehicle.refusal == "vehicle refused arming (result 4): Arm: Throttle too high"
    reported = [r.getMessage() for r in caplog.records if r.getMessage().startswith("vehicle refused")]
    assert reported == [vehicle.refusal]


def test_a_refusal_reason_just_before_the_ack_counts_and_none_is_said_when_none_came():
    vehicle = identified(arm=True)
    vehicle.handle(text("PreArm: Hardware safety switch"), 2.8)
    refused_arm(vehicle, 3.0)
    vehicle.poll(3.9)
    assert vehicle.refusal == ""  # the reason may still come
    vehicle.poll(4.0)
    assert vehicle.refusal == "vehicle refused arming (result 4): PreArm: Hardware safety switch"
    # a reason given long before this refusal is not its reason
    vehicle = identified(arm=True)
    vehicle.handle(text("PreArm: Hardware safety switch"), 1.0)
    refused_arm(vehicle, 3.0)
    vehicle.poll(4.0)
    assert vehicle.refusal == "vehicle refused arming (result 4), no reason given"


def test_a_chunked_text_of_exactly_two_chunks_is_shown_once_no_chunk_follows(caplog):
    # 100 characters: two full chunks and no short last one to end the text
    caplog.set_level(logging.INFO, logger="agvfmu")
    vehicle = identified()
    words = "PreArm: " + "y" * 92
    vehicle.handle(text(words[:50], chunk_id=9, seq=0), 1.0)
    vehicle.handle(text(words[50:], chunk_id=9, seq=1), 1.1)
    vehicle.poll(1.5)
    assert vehicle.last_text == ""  # a third chunk may still come
    vehicle.poll(1.6)
    assert vehicle.last_text == words
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("vehicle says")]
    assert said == [f"vehicle says: {words}"]
    vehicle.poll(3.0)
    assert len([r for r in caplog.records if r.getMessage().startswith("vehicle says")]) == 1


def accepted(command):
    return through_the_wire(
        mavlink.MAVLink_command_ack_message(command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
    )


@pytest.mark.parametrize("on_exit", [OnExit.HOLD, OnExit.DISARM])
def test_the_exit_taken_is_the_state_at_once(on_exit):
    # the vehicle's ACK says it took the exit's HOLD (or disarming): that is its state from then on,
    # not the GUIDED its last HEARTBEAT said (the gateway ends before the next one)
    vehicle = identified(arm=True)
    vehicle.poll(1.0)
    vehicle.handle(accepted(mavlink.MAV_CMD_DO_SET_MODE), 1.1)
    vehicle.handle(heartbeat(GUIDED, ARMED), 1.2)
    assert vehicle.switched_to_guided and vehicle.guided_and_armed
    wanted, message = vehicle.exit_command(on_exit)
    assert not vehicle.exit_done(wanted, message.command)
    vehicle.handle(accepted(message.command), 5.0)
    assert vehicle.exit_done(wanted, message.command)
    assert (vehicle.mode, vehicle.armed) == ((HOLD, True) if on_exit is OnExit.HOLD else (GUIDED, False))
