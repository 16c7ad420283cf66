"""MAVLink fuzzing: seeded random and malformed frames into the gateway's link while it tracks.

The gateway drives the simulated rover in simulated time (so a run is exactly repeatable) while
a fuzzer puts frames on the wire from the rover to the gateway: random bytes, real packets with a
bad CRC, a wrong length, a truncated signature, an unknown message id, cut short, or joined to
garbage; and well-formed messages with NaN and infinite fields from other systems and from the
vehicle's other components. None of that may raise, change what the gateway does, or make a
setpoint: on a datagram link every genuine datagram is parsed on its own, so the fuzzed run must
send exactly the setpoints of the clean run, bit for bit. On a stream link garbage may swallow a
genuine packet; there every setpoint must still be made from a pose the rover really sent.
Garbage alone (the rover silent) stops the vehicle with a named cause.
"""

from __future__ import annotations

import math
import random
import struct

import pytest

from agvfmu.core.params import FIELD_GAINS
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SimRoverOptions
from agvfmu.mavlink.simrun import simulate_gateway

FRAMES = 100_000
ROVER = SimRoverOptions(ready_delay=1.0)
# the vehicle named: the fuzzer's well-formed HEARTBEATs of other rovers could otherwise come first
CONFIG = GatewayConfig(duration=12.0, arm=True, target_system=1)
PLAN = make_plan("warehouse-route", None, FIELD_GAINS)
_NAN = math.nan


def _pack(message: object, system: int, component: int) -> bytes:
    return bytes(message.pack(mavlink.MAVLink(None, srcSystem=system, srcComponent=component)))  # type: ignore[attr-defined]


def _hostile_messages(rng: random.Random) -> list[object]:
    """Well-formed messages a vehicle could be confused by, with NaN, infinite and absurd fields."""
    value = rng.choice([_NAN, math.inf, -math.inf, 1e30, -1e30])
    return [
        mavlink.MAVLink_local_position_ned_message(rng.randrange(2**32), value, value, 0.0, value, 0.0, 0.0),
        mavlink.MAVLink_attitude_message(rng.randrange(2**32), 0.0, 0.0, value, 0.0, 0.0, value),
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, rng.randrange(40), 4, 3
        ),
        mavlink.MAVLink_param_value_message(b"WP_SPEED", value, 9, 2, 0),
        mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 2, 0, 0, 1, 191),
        mavlink.MAVLink_statustext_message(4, bytes(rng.randrange(32, 127) for _ in range(50))),
        mavlink.MAVLink_timesync_message(rng.randrange(1, 2**62), rng.randrange(2**62)),
    ]


def fuzz_frame(rng: random.Random, genuine: bytes) -> bytes:
    """One hostile frame, built from a genuine packet of the rover's (``genuine``) or from nothing."""
    kind = rng.randrange(10)
    if kind == 0:  # random bytes, sometimes starting like a packet
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120)))
        return (bytes([rng.choice([0xFD, 0xFE])]) + data) if rng.random() < 0.5 else data
    if kind == 1:  # a genuine packet with a bad CRC
        bad = bytearray(genuine)
        bad[-1 - rng.randrange(2)] ^= 1 + rng.randrange(255)
        return bytes(bad)
    if kind == 2:  # a wrong payload length byte
        bad = bytearray(genuine)
        bad[1] = (bad[1] + 1 + rng.randrange(254)) % 256
        return bytes(bad)
    if kind == 3:  # cut short
        return genuine[: rng.randrange(1, len(genuine))]
    if kind == 4:  # signed flag set, signature truncated
        bad = bytearray(genuine)
        bad[2] |= mavlink.MAVLINK_IFLAG_SIGNED
        return bytes(bad) + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 13)))
    if kind == 5:  # an unknown message id with a plausible header
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        msg_id = rng.randrange(20000, 2**24)
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256), 1, 1,
                             msg_id & 0xFFFF, msg_id >> 16)  # fmt: skip
        return header + payload + struct.pack("<H", rng.randrange(2**16))
    if kind == 6:  # a genuine packet's header with another payload
        return genuine[:10] + bytes(rng.randrange(256) for _ in range(len(genuine) - 10))
    # a well-formed hostile message from another system, or another component of the vehicle's
    message = rng.choice(_hostile_messages(rng))
    system, component = (rng.randrange(2, 256), 1) if kind in (7, 8) else (1, rng.randrange(2, 256))
    return _pack(message, system, component)


class Fuzzer:
    """A Wire hook on the rover -> gateway direction: each genuine datagram goes through as it is,
    and between them, hostile frames (each its own datagram, or glued to the genuine bytes on a stream)."""

    def __init__(self, seed: int, per_datagram: int, total: int, stream: bool = False) -> None:
        self.rng = random.Random(seed)
        self.per_datagram = per_datagram
        self.left = total
        self.sent = 0
        self.stream = stream

    def __call__(self, data: bytes, now: float) -> list[tuple[float, bytes]]:
        out: list[tuple[float, bytes]] = []
        for _ in range(min(self.per_datagram, self.left)):
            out.append((0.0, fuzz_frame(self.rng, data)))
            self.left -= 1
            self.sent += 1
        out.append((0.0, data))  # the genuine datagram, after the garbage at the same instant
        if self.stream:
            return [(0.0, b"".join(chunk for _, chunk in out))]
        return out


def _setpoints(run) -> list[tuple[float, float, float]]:
    return [(s.time, s.vx, s.yaw_rate) for s in run.rover.setpoints]


@pytest.fixture(scope="module")
def clean():
    run = simulate_gateway(PLAN, CONFIG, ROVER, until=60.0)
    assert run.error is None and run.result.reason == "tracked 12 s"
    return run


@pytest.mark.slow
def test_a_hundred_thousand_hostile_frames_change_nothing_on_a_datagram_link(clean):
    fuzzer = Fuzzer(seed=16, per_datagram=200, total=FRAMES)
    run = simulate_gateway(PLAN, CONFIG, ROVER, downlink=fuzzer, until=60.0)
    assert fuzzer.sent == FRAMES
    assert run.error is None, run.error
    result = run.result
    assert result.reason == "tracked 12 s" and result.fault is None
    # exactly the clean run's setpoints: nothing the fuzzer sent made, changed or delayed one
    assert _setpoints(run) == _setpoints(clean)
    counters = result.counters
    assert counters["bad_data"] > 10_000 and counters["bad_datagrams"] > 10_000
    assert result.foreign > 5_000 and result.other_components > 5_000  # the well-formed hostile ones
    print(f"{fuzzer.sent} frames: {counters}, foreign {result.foreign}, other components "
          f"{result.other_components}; wall {run.wall_time:.1f} s for {run.sim_time:.1f} s simulated")  # fmt: skip


def test_on_a_stream_link_every_setpoint_comes_from_a_pose_the_rover_sent(tmp_path):
    import csv

    import numpy as np

    fuzzer = Fuzzer(seed=61, per_datagram=3, total=20_000, stream=True)
    log_path = tmp_path / "fuzz.csv"
    run = simulate_gateway(
        PLAN, CONFIG, ROVER, downlink=fuzzer, datagrams=False, log_path=log_path, until=60.0
    )
    assert run.error is None, run.error
    assert run.result.fault is None, run.result.fault
    assert run.result.counters["bad_data"] > 1000
    with log_path.open() as stream:
        rows = [r for r in csv.DictReader(stream) if r["state"] == "tracking"]
    assert len(rows) > 200
    # the rover's true poses at its physics ticks (noise-free): every pose the gateway tracked from
    # is one of them, to the float32 of LOCAL_POSITION_NED
    motion = np.array([(m.x, m.y) for m in run.rover.motion])
    for row in rows:
        nearest = np.hypot(motion[:, 0] - float(row["x"]), motion[:, 1] - float(row["y"])).min()
        assert nearest < 1e-5, row


def test_garbage_alone_stops_the_vehicle_with_a_named_cause():
    """The rover goes silent at 6 s; hostile frames keep coming every 5 ms, and well-formed ones from
    other systems among them: the gateway stops the vehicle (zero setpoints) and says why."""
    from agvfmu.mavlink.control import InProcessLaw
    from agvfmu.mavlink.gateway import Gateway
    from agvfmu.mavlink.simrun import SimWorld

    quiet_at = 6.0
    rng = random.Random(5)
    genuine = _pack(mavlink.MAVLink_heartbeat_message(10, 3, 0, 0, 0, 3), 1, 1)
    with SimWorld() as world:
        rover, end = world.rover(ROVER)
        gateway = Gateway(
            world.link(end),
            PLAN,
            InProcessLaw(PLAN.scenario),
            GatewayConfig(duration=30.0, arm=True, target_system=1),
        )

        def garbage() -> None:
            while True:
                world.clock.sleep(0.005)
                end.deliver(fuzz_frame(rng, genuine))

        def silence() -> None:
            rover.send_poses(False)
            rover.send_heartbeats(False)

        world.clock.spawn(garbage, "garbage")
        world.at([(quiet_at, silence)])
        result, error = world.run(gateway.run, "gateway", until=14.0)
        assert isinstance(error, TimeoutError)  # it waits, stopped, for the vehicle to come back
        state = gateway.status.state
        assert state in ("stopped: pose stale", "stopped: vehicle heartbeat lost"), state
        assert gateway.link.counters.bad_data > 1000
        after = [sp for sp in rover.setpoints if sp.time > quiet_at + 0.6]
        assert len(after) > 100 and all(sp.vx == 0.0 and sp.yaw_rate == 0.0 for sp in after)
        moving = [sp for sp in rover.setpoints if sp.time <= quiet_at and sp.vx != 0.0]
        assert len(moving) > 50  # it was tracking before
