"""The link and its transports over loopback sockets and a pseudo-terminal: MAVLink 2 on the
wire, the setpoint's bytes, arrival times, TCP peers leaving, serial ports, and no change to
the process environment on import. The transports' own tests are ``realtime`` (real sockets, a
second or so in all); everything above the transport is tested in simulated time."""

import os
import select
import socket
import struct
import subprocess
import sys
import time

import pytest

from agvfmu.mavlink.ardupilot import VELOCITY_YAW_RATE_MASK, Setpoint
from agvfmu.mavlink.link import Link, LinkError, mavlink
from tests.helpers.loopback import LOOPBACK, free_port, wait_for

SET_POSITION_TARGET_LOCAL_NED = 84


def raw_udp():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(5.0)
    return sock


def test_velocity_yaw_rate_mask_is_1479():
    # x, y, z, ax, ay, az and yaw ignored (bits 0-2, 6-8, 10); velocity and yaw rate used
    assert VELOCITY_YAW_RATE_MASK == 1479 == 0x5C7


@pytest.mark.realtime
def test_a_setpoint_goes_out_as_mavlink_2_with_mask_1479_in_body_ned():
    with raw_udp() as vehicle, Link(f"udpout:{LOOPBACK}:{vehicle.getsockname()[1]}", 1, 191) as link:
        link.send(Setpoint(0.25, -0.125).message(123456, (7, 9)))
        packet, _ = vehicle.recvfrom(512)
    # MAVLink 2 frame: 0xFD, payload length, flags, seq, system, component, 24-bit message id
    assert packet[0] == 0xFD
    length, incompat, _compat, _seq, system, component = struct.unpack_from("<BBBBBB", packet, 1)
    msg_id = int.from_bytes(packet[7:10], "little")
    assert (incompat, system, component, msg_id) == (0, 1, 191, SET_POSITION_TARGET_LOCAL_NED)
    payload = packet[10 : 10 + length] + bytes(53 - length)  # MAVLink 2 trims trailing zeros
    fields = struct.unpack("<I11fHBBB", payload)
    boot_ms, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate, type_mask, target_sys, target_comp, frame = (
        fields
    )
    assert type_mask == 1479
    assert frame == 8  # MAV_FRAME_BODY_NED
    assert (boot_ms, target_sys, target_comp) == (123456, 7, 9)
    assert (vx, yaw_rate) == (0.25, -0.125)
    assert (x, y, z, vy, vz, afx, afy, afz, yaw) == (0.0,) * 9


@pytest.mark.realtime
def test_received_messages_carry_their_arrival_time():
    port = free_port()
    with (
        Link(f"udpin:{LOOPBACK}:{port}", 1, 191) as gateway,
        Link(f"udpout:{LOOPBACK}:{port}", 1, 1) as rover,
    ):
        before = time.monotonic()
        rover.send(rover.mav.attitude_encode(40, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        rover.send(rover.mav.attitude_encode(80, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        assert gateway.wait(5.0)
        time.sleep(0.05)
        received = gateway.receive()
        after = time.monotonic()
    assert [r.message.time_boot_ms for r in received] == [40, 80]
    assert all(before <= r.arrival <= after for r in received)
    assert all(r.message.get_srcSystem() == 1 and r.message.get_srcComponent() == 1 for r in received)
    assert not hasattr(received[0].message, "_arrival")


def pump(link, seconds):
    found = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if link.wait(end - time.monotonic()):
            found += link.receive()
    return found


@pytest.mark.realtime
def test_a_tcp_listener_takes_a_new_peer_after_one_leaves_and_a_client_sees_the_end():
    port = free_port(socket.SOCK_STREAM)
    with Link(f"tcpin:{LOOPBACK}:{port}", 1, 1) as listener:
        for peer_id in (10, 11):
            with Link(f"tcp:{LOOPBACK}:{port}", peer_id, 1) as client:
                client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 0))
                got = pump(listener, 0.3)
                assert [r.message.get_srcSystem() for r in got] == [peer_id]
                listener.send(listener.mav.heartbeat_encode(10, 3, 0, 0, 0))  # to the current peer
                assert [r.message.type for r in pump(client, 0.3)] == [10]
            assert not listener.peer_gone  # a listener listens again
            pump(listener, 0.1)
        client = Link(f"tcp:{LOOPBACK}:{port}", 12, 1)
        pump(listener, 0.1)
    try:
        assert wait_for(lambda: client.wait(0.01) and (client.receive() or True) and client.peer_gone, 5.0)
    finally:
        client.close()


@pytest.mark.realtime
def test_a_serial_port_carries_mavlink_2_both_ways():
    controller, device = os.openpty()
    try:
        with Link(f"{os.ttyname(device)},57600", 1, 191) as link:
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            assert wait_for(lambda: bool(select.select([controller], [], [], 0)[0]), 5.0)
            data = os.read(controller, 512)
            assert data[0] == 0xFD and int.from_bytes(data[7:10], "little") == 0  # a HEARTBEAT
            sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            os.write(controller, bytes(sender.attitude_encode(7, 0, 0, 0.5, 0, 0, 0).pack(sender)))
            got = pump(link, 0.3)
            assert [(r.message.get_type(), r.message.time_boot_ms) for r in got] == [("ATTITUDE", 7)]
    finally:
        os.close(controller)
        os.close(device)


def test_bad_connection_strings_fail_cleanly():
    with pytest.raises(LinkError, match="cannot open"):
        Link("/nonexistent/ttyUSB9,57600", 1, 191)
    with pytest.raises(LinkError, match="HOST:PORT"):
        Link("udpin:5760", 1, 191)
    with pytest.raises(LinkError, match="cannot open"):
        Link(f"tcp:{LOOPBACK}:{free_port(socket.SOCK_STREAM)}", 1, 191)  # nobody listening


def test_importing_the_mavlink_layer_leaves_the_environment_alone():
    code = (
        "import os; os.environ.pop('MAVLINK20', None); os.environ.pop('MAVLINK_DIALECT', None)\n"
        "before = dict(os.environ)\n"
        "import agvfmu.mavlink.gateway, agvfmu.mavlink.simrover\n"
        "assert dict(os.environ) == before, set(os.environ.items()) ^ set(before.items())\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
