"""The smaller defects of the field runs, in simulated time against the simulated rover: what comes
from whom (the vehicle's own messages before its first HEARTBEAT are early, not foreign), a
STATUSTEXT of exactly two full chunks shown, a late COMMAND_ACK not credited to the next rate
request, and no setpoint before the vehicle's speed limit is known.

The wire between the gateway and the rover (an in-memory stream) drops, delays or adds messages
(:func:`tests.helpers.simulated.message_wire`, and bytes put in the gateway's input); the
gateway and the rover are the real ones.
"""

import logging

from agvfmu.core import Response
from agvfmu.mavlink.ardupilot import GUIDED
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SimRoverOptions
from agvfmu.mavlink.simrun import simulate_gateway
from tests.helpers.loopback import packet
from tests.helpers.simulated import message_wire, watch

GAINS = 'name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n'
QUICK = Response(speed_dead_time=0.1, yaw_dead_time=0.05)


def run_through_wire(tmp_path, rewrite, config, rover, during=None, trajectory="arc v=0.3 omega=0.2"):
    """A gateway run whose downlink goes through ``rewrite``; ``during(start)`` schedules what else
    happens (:class:`agvfmu.mavlink.simrun.SimStart`). Returns the result, the rover, and
    (simulated s, type) of each message the rover sent."""
    gains = tmp_path / "gains.toml"
    gains.write_text(GAINS)
    plan = make_plan(trajectory, gains)
    forwarded = []
    downlink = message_wire(rewrite or (lambda msg, now: None), forwarded)
    run = simulate_gateway(
        plan, config, rover, datagrams=False, downlink=downlink, on_start=during, until=40.0, after=0.2
    )
    assert run.error is None, run.error
    return run.result, run.rover, forwarded


def test_only_other_systems_are_foreign_and_the_vehicles_early_poses_are_not(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="agvfmu")
    first = []  # simulated s of the rover's first message

    def late_heartbeats(msg, now):
        # the rover's HEARTBEATs of its first 2.5 s are lost; its 1 Hz poses come through meanwhile
        if not first:
            first.append(now)
        return [] if msg.get_type() == "HEARTBEAT" and now < first[0] + 2.5 else None

    words = "Rover: " + "z" * 93  # 100 characters: two full chunks, no short one to end the text

    def others_speak(start):
        watch(
            start.world.clock,
            lambda: start.program.vehicle.system is not None,
            lambda: speak(start.transport),
        )

    def speak(gateway_input):
        gcs = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
        )
        other_vehicle = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, GUIDED, 4, 3
        )
        gimbal_says = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"gimbal ready", 0, 0)
        gateway_input.deliver(packet(gcs, 255, 190))  # a ground station: another system
        gateway_input.deliver(packet(other_vehicle, 2, 1))  # another vehicle
        gateway_input.deliver(packet(gimbal_says, 1, mavlink.MAV_COMP_ID_GIMBAL))  # the vehicle's own gimbal
        data = words.encode()
        for seq in range(2):
            chunk = mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_WARNING, data[50 * seq : 50 * seq + 50], 21, seq
            )
            gateway_input.deliver(packet(chunk), 0.05 * seq)

    rover = SimRoverOptions(ready_delay=0.2, response=QUICK)
    config = GatewayConfig(duration=1.0, arm=True)
    result, sim, forwarded = run_through_wire(tmp_path, late_heartbeats, config, rover, others_speak)
    assert result.reason == "tracked 1 s"
    early_poses = [t for t, kind in forwarded if kind == "LOCAL_POSITION_NED" and t < first[0] + 2.5]
    assert len(early_poses) == 3  # the vehicle spoke before its first HEARTBEAT came through (1 Hz poses)
    assert result.early == 2 * len(early_poses)  # its poses (both halves) before it was known: early
    assert result.foreign == 2  # the ground station and the other vehicle, only
    assert result.other_components == 1  # the gimbal: the vehicle's system, not the vehicle
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("vehicle says: ")]
    assert said.count(f"vehicle says: {words}") == 1, said
    assert "vehicle says: gimbal ready" not in said  # not the vehicle's autopilot


def test_a_late_ack_of_a_repeated_rate_request_is_not_taken_for_the_next_request(tmp_path):
    # a slow link: the rover's rate answers take 0.3 s, the first one 1.2 s, so the gateway repeats
    # its first request (50 Hz, which the rover DENIES). The repeated request's DENIED comes after
    # the first one's: taken for the next request (40 Hz), it would push that down to 25 Hz.
    delays = []

    def slow_rate_acks(msg, now):
        if msg.get_type() == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            delays.append((1.2 if not delays else 0.3, msg.result))
            return [(delays[-1][0], bytes(msg.get_msgbuf()))]
        return None

    rover = SimRoverOptions(ready_delay=0.2, response=QUICK)
    config = GatewayConfig(rate=50.0, duration=1.0, arm=True)
    result, sim, _ = run_through_wire(tmp_path, slow_rate_acks, config, rover)
    denied = mavlink.MAV_RESULT_DENIED
    assert delays[:2] == [(1.2, denied), (0.3, denied)]  # the request was repeated: two answers to 50 Hz
    assert result.reason == "tracked 1 s"
    assert result.pose_rate == 40.0 and result.control_rate == 40.0  # the most the rover grants


def test_no_setpoint_goes_out_before_the_vehicles_speed_limit_is_known(tmp_path, caplog):
    # the vehicle is already GUIDED and armed (a person did it); its WP_SPEED answer comes 2 s late.
    # Engaging before it, the gateway would send the law's 0.5 m/s against a limit of 0.25 m/s.
    caplog.set_level(logging.INFO, logger="agvfmu")
    answered = []

    def late_wp_speed(msg, now):
        if msg.get_type() == "PARAM_VALUE" and str(msg.param_id).rstrip("\x00") == "WP_SPEED":
            answered.append(now + 2.0)
            return [(2.0, bytes(msg.get_msgbuf()))]
        return None

    def person_arms(start):
        sim = start.rover
        watch(
            start.world.clock, lambda: sim.ready, lambda: (sim.set_mode(GUIDED), setattr(sim, "armed", True))
        )

    rover = SimRoverOptions(ready_delay=0.1, wp_speed=0.25, response=QUICK)
    config = GatewayConfig(duration=1.5, pinned_time=30.0)  # held at 0.25 m/s all along
    result, sim, _ = run_through_wire(tmp_path, late_wp_speed, config, rover, person_arms, "line v=0.5")
    assert result.reason == "tracked 1.5 s" and answered
    assert abs(result.speed_max - 0.25) < 1e-7
    moving = [s for s in sim.setpoints if s.vx != 0.0]
    assert moving and moving[0].time > answered[0]  # not one before the limit was in
    assert max(abs(s.vx) for s in moving) <= 0.25 + 1e-7
    assert any("waiting for WP_SPEED" in r.getMessage() for r in caplog.records)
