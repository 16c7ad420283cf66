"""The simulated rover answers as DESIGN §8 (and Rover's own sources) say, in simulated time.

A ground station (:class:`Client`, system 255) talks to the rover over an in-memory datagram link
(UDP-like); its waits are simulated (it runs as an actor on the rover's clock,
:func:`tests.helpers.simulated.run_actor`), so what it sees at each moment is exact.
"""

import math

import pytest

from agvfmu.core import Response
from agvfmu.mavlink.ardupilot import GUIDED, HOLD, MANUAL, VELOCITY_YAW_RATE_MASK
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.simrover import ACKERMANN, SimRoverOptions
from agvfmu.mavlink.simrun import SimWorld
from tests.helpers.simulated import run_actor


class Client:
    """A ground station on the rover's link that collects what comes back (with the arrival times)."""

    def __init__(self, world, end):
        self.link = world.link(end, 255, 190)
        self.clock = world.clock
        self.received = []
        self.arrivals = []

    def pump(self, seconds):
        end = self.clock.monotonic() + seconds
        while self.clock.monotonic() < end:
            if self.link.wait(end - self.clock.monotonic()):
                for item in self.link.receive():
                    self.received.append(item.message)
                    self.arrivals.append(item.arrival)

    def command(self, command, *params):
        self.link.send(
            self.link.mav.command_long_encode(1, 1, command, 0, *params, *[0.0] * (7 - len(params)))
        )
        self.pump(0.3)
        acks = [m for m in self.received if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result if acks else None

    def setpoint(self, vx, yaw_rate, mask=VELOCITY_YAW_RATE_MASK, frame=mavlink.MAV_FRAME_BODY_NED):
        self.link.send(
            self.link.mav.set_position_target_local_ned_encode(
                0, 1, 1, frame, mask, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, yaw_rate
            )
        )
        self.pump(0.1)

    def texts(self):
        """Texts, with chunked ones (same id) joined."""
        joined = {}
        for m in self.of("STATUSTEXT"):
            joined[m.id or id(m)] = joined.get(m.id or id(m), "") + m.text
        return list(joined.values())

    def of(self, kind):
        return [m for m in self.received if m.get_type() == kind]


@pytest.fixture
def rover_and_client():
    options = SimRoverOptions(ready_delay=1.0, response=Response(), wp_speed=1.5)
    with SimWorld() as world:
        rover, end = world.rover(options, duration=30.0)
        client = Client(world, end)
        client.link.send(
            client.link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        )
        yield world, rover, client


def test_simrover_speaks_ardupilot_rover(rover_and_client):
    world, rover, client = rover_and_client
    run_actor(world, lambda: speaks_ardupilot_rover(rover, client))


def speaks_ardupilot_rover(rover, client):
    client.pump(0.5)
    beat = client.of("HEARTBEAT")[-1]
    assert (beat.type, beat.autopilot, beat.custom_mode) == (
        mavlink.MAV_TYPE_GROUND_ROVER,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        MANUAL,
    )
    assert beat.get_srcSystem() == 1 and beat.get_srcComponent() == 1
    assert not client.of("LOCAL_POSITION_NED")  # no EKF origin yet
    # arming refused until ready, with the reason
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED
    refusal = [
        i for i, m in enumerate(client.received)
        if m.get_type() == "STATUSTEXT" and m.text.startswith("Arm: ")
    ]  # fmt: skip
    ack = next(
        i for i, m in enumerate(client.received)
        if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    )  # fmt: skip
    assert refusal and refusal[0] > ack  # the reason comes after the acknowledgement, as ArduPilot's
    # stream rates: above the maximum DENIED, below accepted, and the two arrive together
    assert client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 1e6 / 50) == mavlink.MAV_RESULT_DENIED
    assert client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 1e6 / 25) == mavlink.MAV_RESULT_ACCEPTED
    assert client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1e6 / 25) == mavlink.MAV_RESULT_ACCEPTED
    client.link.send(client.link.mav.param_request_read_encode(1, 1, b"WP_SPEED", -1))
    client.pump(1.0)
    assert client.of("PARAM_VALUE")[-1].param_value == pytest.approx(1.5)
    positions, attitudes = client.of("LOCAL_POSITION_NED"), client.of("ATTITUDE")
    assert len(positions) >= 15  # 25 Hz once ready
    assert {p.time_boot_ms for p in positions[-10:]} <= {a.time_boot_ms for a in attitudes}
    # GUIDED by SET_MODE and by DO_SET_MODE; then armed
    client.link.send(client.link.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD))
    client.pump(0.2)
    assert rover.state == (HOLD, False)
    assert client.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED) == 0
    assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert rover.state == (GUIDED, True)

    # a setpoint without the acceleration-ignore bits is dropped, with Rover's message
    no_accel = VELOCITY_YAW_RATE_MASK & ~(
        mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    )
    client.setpoint(1.0, 0.0, mask=no_accel)
    assert not rover.setpoints[-1].acted_on and any("set ACC_IGNORE in mask" in t for t in client.texts())
    client.setpoint(1.0, 0.0, frame=mavlink.MAV_FRAME_BODY_FRD)  # frame 12: silently ignored
    assert not rover.setpoints[-1].acted_on
    # velocity + yaw rate: speed capped at WP_SPEED; yaw_rate clockwise = omega counter-clockwise negative
    client.setpoint(3.0, 0.5)
    assert rover.setpoints[-1].acted_on
    client.pump(0.5)
    assert rover.motion[-1].v == pytest.approx(1.5) and rover.motion[-1].omega == pytest.approx(-0.5)
    att = client.of("ATTITUDE")[-1]
    assert att.yawspeed == pytest.approx(0.5, abs=1e-6)  # NED clockwise
    # no setpoint for 3 s: Rover says so and brakes
    client.pump(3.3)
    assert "target not received last 3secs, stopping" in client.texts()
    assert rover.motion[-1].v == 0.0 and rover.state == (GUIDED, True)
    # outside GUIDED, setpoints are ignored
    rover.set_mode(HOLD)
    client.setpoint(0.5, 0.0)
    assert not rover.setpoints[-1].acted_on
    client.pump(0.2)
    assert rover.motion[-1].v == 0.0
    # the position stream is the plant's pose in NED: x north, y east
    last = client.of("LOCAL_POSITION_NED")[-1]
    m = rover.motion[-1]
    assert (last.x, last.y) == pytest.approx((m.y, m.x), abs=1e-3)
    assert math.hypot(last.x, last.y) > 1.0  # it drove


def armed_client(options, body, duration=20.0):
    """``body(rover, client)`` in simulated time, with a rover that a client has put in GUIDED, armed,
    with 25 Hz poses."""
    with SimWorld() as world:
        rover, end = world.rover(options, duration=duration)
        client = Client(world, end)

        def prepared():
            client.link.send(
                client.link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            )
            client.pump(0.3)
            for msg_id in (32, 30):
                assert client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / 25) == 0
            mode = client.command(
                mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED
            )
            assert mode == 0
            assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            body(rover, client)

        run_actor(world, prepared)


def _param(client, name):
    client.link.send(client.link.mav.param_request_read_encode(1, 1, name.encode(), -1))
    client.pump(0.2)
    values = [m.param_value for m in client.of("PARAM_VALUE") if m.param_id == name]
    return values[-1] if values else None


def test_turn_rate_parameter_caps_the_yaw_rate_and_timesync_is_answered():
    options = SimRoverOptions(ready_delay=0.0, response=Response(), turn_rate_max=45.0)

    def body(rover, client):
        assert _param(client, "ATC_STR_RAT_MAX") == 45.0
        assert _param(client, "WP_SPEED") == options.wp_speed
        client.setpoint(0.0, 3.0)
        client.pump(0.3)
        assert rover.motion[-1].omega == pytest.approx(-math.radians(45.0))
        sent = client.clock.monotonic()
        client.link.send(client.link.mav.timesync_encode(0, 123456789))
        client.pump(0.2)
        replies = [(t, m) for t, m in zip(client.arrivals, client.received, strict=True)
                   if m.get_type() == "TIMESYNC" and m.ts1 == 123456789]  # fmt: skip
        assert len(replies) == 1 and replies[0][1].tc1 > 0
        arrival, reply = replies[0]
        assert arrival - sent <= 1.0 / options.physics_rate + 1e-9  # answered within the rover's tick
        # tc1 is the rover's boot clock in ns: it matches the time_boot_ms of the poses before it (25 Hz)
        boot_ms = max(
            m.time_boot_ms
            for t, m in zip(client.arrivals, client.received, strict=True)
            if m.get_type() == "LOCAL_POSITION_NED" and t <= arrival
        )
        assert 0.0 <= reply.tc1 * 1e-6 - boot_ms <= 1000.0 / 25 + 1.0

    armed_client(options, body)


def test_poses_go_out_late_by_the_pose_delay_stamped_with_their_measurement_time():
    options = SimRoverOptions(ready_delay=0.0, response=Response(pose_delay=0.2))

    def body(rover, client):
        client.setpoint(0.5, 0.0)
        client.pump(1.0)
        start = len(client.received)
        client.pump(1.0)
        arrivals = [
            (arrival - rover._boot, msg.time_boot_ms * 1e-3, msg)
            for arrival, msg in zip(client.arrivals[start:], client.received[start:], strict=True)
            if msg.get_type() == "LOCAL_POSITION_NED"
        ]
        assert len(arrivals) == 25  # 25 Hz
        ages = [arrival - stamp for arrival, stamp, _ in arrivals]
        assert min(ages) > 0.2 - 1e-9 and max(ages) < 0.2 + 1e-3 + 1e-9  # the delay, and the ms of the stamp
        # the position is the one at the stamp, not at the sending: a straight line at 0.5 m/s
        motion = {round(m.time - rover._boot, 2): m for m in rover.motion}
        for _, stamp, msg in arrivals:
            true = motion[round(stamp, 2)]
            assert (msg.x, msg.y) == pytest.approx((true.y, true.x), abs=1e-6)

    armed_client(options, body)


def test_ackermann_frame_cannot_turn_in_place_and_noise_is_seeded():
    options = SimRoverOptions(ready_delay=0.0, response=ACKERMANN, noise_position_std=0.01, noise_seed=3)

    def body(rover, client):
        client.setpoint(0.0, 1.0)
        client.pump(0.6)
        assert abs(rover.motion[-1].omega) < 1e-9  # asked to turn at rest: it does not
        client.setpoint(0.5, 0.2)
        client.pump(1.5)
        # below 1 m/s the yaw rate delivered is the speed (m/s) times the rate asked (0.5 asked,
        # about 0.6 driven: the car's speed overshoots before its trim settles)
        last = rover.motion[-1]
        assert 0.45 < last.v < 0.7 and last.omega == pytest.approx(-0.2 * last.v, rel=1e-6)
        positions = client.of("LOCAL_POSITION_NED")[-10:]
        truth = {round(m.time - rover._boot, 2): m for m in rover.motion}
        errors = [msg.x - truth[round(msg.time_boot_ms * 1e-3, 2)].y for msg in positions]
        assert errors and 0.0 < max(abs(e) for e in errors) < 0.05

    armed_client(options, body)
