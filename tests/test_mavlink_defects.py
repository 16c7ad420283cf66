"""The smaller defects of the field runs, over loopback against the simulated rover: what comes from
whom (the vehicle's own messages before its first HEARTBEAT are early, not foreign), a STATUSTEXT of
exactly two full chunks shown, a late COMMAND_ACK not credited to the next rate request, and no
setpoint before the vehicle's speed limit is known.

The wire between the gateway and the rover is a relay (:class:`tests.helpers.loopback.Relay`) that
drops, delays or adds messages; the gateway and the rover are the real ones.
"""

import logging
import socket
import threading
import time

from agvfmu.core import Response
from agvfmu.mavlink.ardupilot import GUIDED
from agvfmu.mavlink.control import InProcessLaw
from agvfmu.mavlink.gateway import Gateway, GatewayConfig
from agvfmu.mavlink.link import Link, mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SimRoverOptions
from tests.helpers.loopback import LOOPBACK, free_port, packet, relay_thread, rover_thread, wait_for

GAINS = 'name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n'
QUICK = Response(speed_dead_time=0.1, yaw_dead_time=0.05)


def run_through_relay(tmp_path, rewrite, config, rover, during=None, trajectory="arc v=0.3 omega=0.2"):
    """A library gateway run through a relay with ``rewrite``; ``during(gateway, relay, sim)`` in the meantime."""
    gains = tmp_path / "gains.toml"
    gains.write_text(GAINS)
    plan = make_plan(trajectory, gains)
    port = free_port(socket.SOCK_STREAM)
    with rover_thread(f"tcpin:{LOOPBACK}:{port}", rover, duration=40.0) as sim:
        with relay_thread(port, rewrite) as relay, Link(relay.url, 1, 191) as link:
            gateway = Gateway(link, plan, InProcessLaw(plan.scenario), config)
            outcome = {}
            thread = threading.Thread(target=lambda: outcome.update(result=gateway.run()), daemon=True)
            thread.start()
            if during is not None:
                during(gateway, relay, sim)
            thread.join(timeout=20.0)
            if thread.is_alive():  # a run that never got going: stop it, and say where it was
                gateway.request_stop("test timeout")
                thread.join(timeout=10.0)
            assert not thread.is_alive()
        time.sleep(0.2)
    return outcome["result"], sim, relay


def test_only_other_systems_are_foreign_and_the_vehicles_early_poses_are_not(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="agvfmu")
    start = []

    def late_heartbeats(msg, now):
        # the rover's HEARTBEATs of its first 2.5 s are lost; its 1 Hz poses come through meanwhile
        if not start:
            start.append(now)
        return [] if msg.get_type() == "HEARTBEAT" and now < start[0] + 2.5 else None

    words = "Rover: " + "z" * 93  # 100 characters: two full chunks, no short one to end the text

    def others_speak(gateway, relay, sim):
        assert wait_for(lambda: gateway.vehicle.system is not None, 10.0)
        gcs = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
        )
        other_vehicle = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, GUIDED, 4, 3
        )
        gimbal_says = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"gimbal ready", 0, 0)
        relay.inject(packet(gcs, 255, 190))  # a ground station: another system
        relay.inject(packet(other_vehicle, 2, 1))  # another vehicle
        relay.inject(packet(gimbal_says, 1, mavlink.MAV_COMP_ID_GIMBAL))  # the vehicle's own gimbal
        data = words.encode()
        for seq in range(2):
            chunk = mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_WARNING, data[50 * seq : 50 * seq + 50], 21, seq
            )
            relay.inject(packet(chunk), 0.05 * seq)

    rover = SimRoverOptions(ready_delay=0.2, response=QUICK)
    config = GatewayConfig(duration=1.0, arm=True)
    result, sim, relay = run_through_relay(tmp_path, late_heartbeats, config, rover, others_speak)
    assert result.reason == "tracked 1 s"
    early_poses = [t for t, kind in relay.forwarded if kind == "LOCAL_POSITION_NED" and t < start[0] + 2.5]
    assert len(early_poses) >= 2  # the vehicle spoke before its first HEARTBEAT came through
    assert result.early >= 2 * len(early_poses)  # its poses (both halves) before it was known: early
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
    result, sim, relay = run_through_relay(tmp_path, slow_rate_acks, config, rover)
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

    def person_arms(gateway, relay, sim):
        assert wait_for(lambda: sim.ready, 5.0)
        sim.set_mode(GUIDED)
        sim.armed = True

    rover = SimRoverOptions(ready_delay=0.1, wp_speed=0.25, response=QUICK)
    config = GatewayConfig(duration=1.5, pinned_time=30.0)  # held at 0.25 m/s all along
    result, sim, relay = run_through_relay(tmp_path, late_wp_speed, config, rover, person_arms, "line v=0.5")
    assert result.reason == "tracked 1.5 s" and answered
    assert abs(result.speed_max - 0.25) < 1e-7
    moving = [s for s in sim.setpoints if s.vx != 0.0]
    assert moving and moving[0].time > answered[0]  # not one before the limit was in
    assert max(abs(s.vx) for s in moving) <= 0.25 + 1e-7
    assert any("waiting for WP_SPEED" in r.getMessage() for r in caplog.records)
