"""Malformed input thrown at the gateway's link while it tracks, in simulated time: it keeps running,
counts the junk, and its commands stay those of the law on the genuine poses.

The gateway is configured as ``agvfmu gateway --connect udpin:... --trajectory "arc v=0.3
omega=0.15" --duration 12 --arm --gains FILE --log FILE`` configures it; the link is an in-memory
datagram pair (UDP-like: a datagram is parsed on its own), and the junk datagrams are put in the
gateway's input at simulated times, among the rover's. Over real UDP: tests/test_mavlink_realtime.py.
"""

import csv
import random

import numpy as np

from agvfmu.core import Gains, ReferenceSample, Vehicle, body_velocity, track
from agvfmu.core.params import FIELD_GAINS
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from agvfmu.mavlink.simrun import simulate_gateway
from tests.helpers.simulated import message_wire, watch

ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)
GAINS = Gains(0.5, 1.0, 4.0, 3.0)
BATCH, EVERY = 20, 0.008  # datagrams, s: about 2,500 datagrams a second, for about 4 s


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
    datagrams = list(junk(random.Random(2024)))
    window = []

    def fuzz(start):
        clock, rover, gateway_input = start.world.clock, start.rover, start.transport

        def throw(i):
            for datagram in datagrams[i : i + BATCH]:
                gateway_input.deliver(datagram)
            if i + BATCH < len(datagrams):
                clock.at(clock.monotonic() + EVERY, lambda: throw(i + BATCH))
            else:
                window.append(clock.monotonic())

        def begin():  # past the start transient of the arc
            window.append(clock.monotonic())
            throw(0)

        acting = lambda: rover.setpoints and rover.setpoints[-1].acted_on  # noqa: E731
        watch(clock, acting, lambda: clock.at(clock.monotonic() + 3.0, begin))

    plan = make_plan("arc v=0.3 omega=0.15", gains, FIELD_GAINS)
    config = GatewayConfig(duration=12.0, arm=True)
    forwarded = []
    downlink = message_wire(lambda msg, now: None, forwarded)  # counts what the rover sends
    run = simulate_gateway(
        plan, config, ROVER, log_path=log_path, downlink=downlink, on_start=fuzz, until=60.0
    )
    assert run.error is None, run.error
    result, sent = run.result, len(datagrams)
    fuzz_start, fuzz_end = window
    counters = result.counters
    print(
        f"malformed: sent {sent} junk datagrams over {fuzz_end - fuzz_start:.1f} s, the gateway counted "
        f"{counters['bad_datagrams']} ({counters['bad_data']} malformed pieces); it received "
        f"{counters['messages']} good messages ({run.wall_time:.1f} s wall)"
    )
    assert result.reason == "tracked 12 s" and result.fault is None
    # every junk datagram is counted as bad, but for those that parsed as a message of an id the
    # dialect does not know (a bit flipped in a message id: pymavlink has no CRC to check it with)
    assert sent - counters["unknown"] <= counters["bad_datagrams"] <= sent
    # and every message the gateway took is one the rover sent
    assert counters["messages"] == len(forwarded)
    with log_path.open() as stream:
        rows = list(csv.DictReader(stream))
    during = [r for r in rows if fuzz_start <= float(r["wall_time"]) <= fuzz_end]
    assert during and all(r["state"] == "tracking" for r in during)  # never stale, never stopped
    assert len(during) >= 25 * (fuzz_end - fuzz_start) - 1  # and no tick lost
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
