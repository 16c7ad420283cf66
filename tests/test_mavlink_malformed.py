"""Malformed input thrown at the gateway's UDP port while it tracks: it keeps running, counts
the junk, and its commands stay those of the law on the genuine poses."""

import csv
import random
import socket
import time

import numpy as np

from agvfmu.core import Gains, ReferenceSample, Vehicle, body_velocity, track
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from tests.helpers.loopback import LOOPBACK, free_port, gateway_process, rover_thread, summary_of

ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)
GAINS = Gains(0.5, 1.0, 4.0, 3.0)


def junk(rng):
    """10,000 random datagrams, then truncated and corrupted MAVLink packets (never a valid one)."""
    for _ in range(10_000):
        yield rng.randbytes(rng.randint(1, 280))
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(500):
        messages = (
            mavlink.MAVLink_local_position_ned_message(k, 40.0, -40.0, 0.0, 9.0, 9.0, 0.0),
            mavlink.MAVLink_attitude_message(k, 0.0, 0.0, 2.0, 0.0, 0.0, 5.0),
            mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GROUND_ROVER, 3, 0, 4, 4, 3),
        )
        packet = bytearray(messages[k % 3].pack(encoder))
        if k % 2:
            yield bytes(packet[: rng.randint(1, len(packet) - 1)])  # truncated
        else:
            packet[rng.randint(1, len(packet) - 1)] ^= 1 << rng.randint(0, 7)  # one bit flipped
            yield bytes(packet)


def test_gateway_survives_and_counts_malformed_input(tmp_path):
    gains = tmp_path / "gains.toml"
    gains.write_text('name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n')
    log_path = tmp_path / "gateway.csv"
    port = free_port()
    args = ["--connect", f"udpin:{LOOPBACK}:{port}", "--trajectory", "arc v=0.3 omega=0.15", "--duration", "12",
            "--arm", "--gains", str(gains), "--log", str(log_path)]  # fmt: skip
    rng = random.Random(2024)
    sent = 0
    with gateway_process(args) as gateway:
        time.sleep(1.0)
        with rover_thread(f"udpout:{LOOPBACK}:{port}", ROVER) as rover:
            deadline = time.monotonic() + 20.0
            while not (rover.setpoints and rover.setpoints[-1].acted_on) and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(3.0)  # past the start transient of the arc
            fuzz_start = time.monotonic()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzzer:
                for i, datagram in enumerate(junk(rng)):
                    fuzzer.sendto(datagram, (LOOPBACK, port))
                    sent += 1
                    if i % 20 == 19:
                        time.sleep(0.008)  # about 2,000 datagrams a second, for about 6 s
            fuzz_end = time.monotonic()
            out, err = gateway.communicate(timeout=40)
    assert gateway.returncode == 0, out + err
    summary = summary_of(out)
    print(
        f"malformed: sent {sent} junk datagrams, the gateway counted {summary['bad_datagrams']} "
        f"({summary['bad_data']} malformed pieces); it received {summary['messages']} good messages"
    )
    assert summary["reason"] == "tracked 12 s"
    assert 0.95 * sent <= summary["bad_datagrams"] <= sent
    with log_path.open() as stream:
        rows = list(csv.DictReader(stream))
    during = [r for r in rows if fuzz_start <= float(r["wall_time"]) <= fuzz_end]
    assert during and all(r["state"] == "tracking" for r in during)  # never stale, never stopped
    vehicle = Vehicle(0.1, 0.5)
    for r in during:
        f = {k: float(v) for k, v in r.items() if k != "state"}
        ref = ReferenceSample(
            *(f[k] for k in ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref"))
        )
        out_ = track(ref, f["x"], f["y"], f["theta"], GAINS, vehicle)
        v, omega = body_velocity(out_.omega_left, out_.omega_right, vehicle)
        np.testing.assert_allclose([f["v_sp"], f["yaw_rate_sp"]], [v, -omega], atol=1e-9)
        assert abs(f["x"]) < 10 and abs(f["y"]) < 10  # no forged pose got through
    error = np.hypot([float(r["x_e"]) for r in during], [float(r["y_e"]) for r in during])
    assert error.max() < 0.05
