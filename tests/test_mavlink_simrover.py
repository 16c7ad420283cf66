"""The simulated rover answers as DESIGN §8 (and Rover's own sources) say, over loopback UDP."""

import math
import time

import pytest

from agvfmu.mavlink.ardupilot import GUIDED, HOLD, MANUAL, VELOCITY_YAW_RATE_MASK
from agvfmu.mavlink.link import Link, mavlink
from agvfmu.mavlink.simrover import SimRoverOptions
from tests.helpers.loopback import LOOPBACK, rover_thread


class Client:
    """A ground station on the rover's UDP port that collects what comes back."""

    def __init__(self, port):
        self.link = Link(f"udpout:{LOOPBACK}:{port}", 255, 190)
        self.received = []

    def pump(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if self.link.wait(end - time.monotonic()):
                self.received.extend(item.message for item in self.link.receive())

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
    options = SimRoverOptions(ready_delay=1.0, dead_time=0.0, wheel_lag=0.0, accel_max=0.0, wp_speed=1.5)
    with rover_thread(f"udpin:{LOOPBACK}:0", options, duration=30.0) as rover:
        client = Client(rover.link.local_address()[1])
        client.link.send(
            client.link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        )
        yield rover, client
        client.link.close()


def test_simrover_speaks_ardupilot_rover(rover_and_client):
    rover, client = rover_and_client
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
    assert any(t.startswith("PreArm") for t in client.texts())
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
