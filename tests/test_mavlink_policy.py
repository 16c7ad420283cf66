"""The paths a rover's integrator walks that used to send a command that should never be sent (issue 16),
each end to end: the real gateway or identify against the simulated rover, in simulated time.

Every test names the defect it pins; each fails on the code before the vehicle session and the
command pipeline (the old behaviour re-introduced makes it fail: see the closing note of issue 16).
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import pytest

from agvfmu.core import Response
from agvfmu.core.params import FIELD_GAINS
from agvfmu.mavlink.control import InProcessLaw
from agvfmu.mavlink.gateway import Gateway, GatewayConfig
from agvfmu.mavlink.identify import Identifier, IdentifyConfig, IdentifyError
from agvfmu.mavlink.link import Link, LinkError, mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SimRoverOptions
from agvfmu.mavlink.simrun import SimWorld, simulate_gateway, simulate_identify
from agvfmu.mavlink.vehicle import GatewayError

ROVER = SimRoverOptions(ready_delay=1.0)
ROUTE = make_plan("warehouse-route", None, FIELD_GAINS)
LINE = make_plan("line v=0.4", None, FIELD_GAINS)


def _messages(data: bytes) -> list[object]:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


class Tap:
    """A Wire hook that keeps every message going one way (and lets it through, or not)."""

    def __init__(self, drop: object = None) -> None:
        self.messages: list[object] = []
        self.drop = drop

    def __call__(self, data: bytes, now: float) -> list[tuple[float, bytes]] | None:
        messages = _messages(data)
        self.messages.extend(messages)
        if self.drop is not None and any(self.drop(m) for m in messages):  # type: ignore[operator]
            return []
        return None

    def kinds(self) -> set[str]:
        return {m.get_type() for m in self.messages}  # type: ignore[attr-defined]


# -- any ArduPilot vehicle taken for a rover ------------------------------------------------------------


@pytest.mark.parametrize("mav_type", [mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_HELICOPTER])
def test_a_copter_with_arm_is_refused_and_never_sent_a_mode_an_arming_or_a_setpoint(mav_type):
    tap = Tap()
    copter = replace(ROVER, mav_type=mav_type)
    run = simulate_gateway(ROUTE, GatewayConfig(arm=True, duration=5.0), copter, uplink=tap, until=30.0)
    assert isinstance(run.error, GatewayError)
    assert "not an ArduPilot Rover" in str(run.error) and "MAV_TYPE_" in str(run.error)
    assert tap.kinds() <= {"HEARTBEAT"}, tap.kinds()  # no COMMAND_LONG (mode 15, arming), no setpoint
    assert run.rover.state[1] is False and run.rover.setpoints == []
    # identify too
    tap = Tap()
    run = simulate_identify(IdentifyConfig(arm=True), copter, uplink=tap, until=30.0)
    assert isinstance(run.error, GatewayError) and "not an ArduPilot Rover" in str(run.error)
    assert tap.kinds() <= {"HEARTBEAT"}


# -- WP_SPEED of 0 or not finite driven with no limit and no jump check ----------------------------------


@pytest.mark.parametrize("wp_speed", [0.0, math.nan])
def test_a_vehicle_without_a_speed_limit_is_refused_before_it_is_armed(wp_speed):
    tap = Tap()
    rover = replace(ROVER, wp_speed=0.0) if wp_speed == 0.0 else ROVER
    drop_nan = None
    if wp_speed != 0.0:  # the vehicle reports a NaN WP_SPEED: rewrite its PARAM_VALUE on the wire

        def drop_nan(data: bytes, now: float) -> list[tuple[float, bytes]] | None:
            out = []
            for m in _messages(data):
                if m.get_type() == "PARAM_VALUE" and m.param_id == "WP_SPEED":  # type: ignore[attr-defined]
                    m = mavlink.MAVLink_param_value_message(b"WP_SPEED", math.nan, 9, 2, 0)
                out.append((0.0, bytes(m.pack(mavlink.MAVLink(None, 1, 1)))))  # type: ignore[attr-defined]
            return out

    run = simulate_gateway(ROUTE, GatewayConfig(arm=True, duration=5.0), rover, uplink=tap, downlink=drop_nan,
                           until=30.0)  # fmt: skip
    assert (
        isinstance(run.error, GatewayError)
        and "WP_SPEED" in str(run.error)
        and "--speed-max" in str(run.error)
    )
    commands = [m.command for m in tap.messages if m.get_type() == "COMMAND_LONG"]  # type: ignore[attr-defined]
    assert (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in commands and mavlink.MAV_CMD_DO_SET_MODE not in commands
    )
    assert "SET_POSITION_TARGET_LOCAL_NED" not in tap.kinds()


def test_with_a_given_speed_limit_a_vehicle_without_one_is_driven_within_it():
    run = simulate_gateway(make_plan("line v=0.3", None, FIELD_GAINS), GatewayConfig(arm=True, duration=6.0, speed_max=0.6),
                           replace(ROVER, wp_speed=0.0), until=60.0)  # fmt: skip
    assert run.error is None and run.result.reason == "tracked 6 s"
    assert max(abs(s.vx) for s in run.rover.setpoints) <= 0.6 + 1e-9
    assert run.result.speed_max == 0.6


# -- identify without a finiteness check ------------------------------------------------------------------


def _nan_positions_after(t_bad: float):
    def rewrite(data: bytes, now: float) -> list[tuple[float, bytes]] | None:
        if now < t_bad:
            return None
        out = []
        for m in _messages(data):
            if m.get_type() == "LOCAL_POSITION_NED":  # type: ignore[attr-defined]
                m.x = math.nan  # type: ignore[attr-defined]
            out.append((0.0, bytes(m.pack(mavlink.MAVLink(None, 1, 1)))))  # type: ignore[attr-defined]
        return out

    return rewrite


def test_identify_stops_on_a_pose_that_is_not_finite():
    # driving starts at about 2 s (ready after 1 s, then rates and TIMESYNC)
    run = simulate_identify(IdentifyConfig(arm=True), ROVER, downlink=_nan_positions_after(6.0), until=60.0,
                            after=3.0)  # fmt: skip
    assert isinstance(run.error, IdentifyError), run.error
    assert "pose not finite: y (north) = nan" in str(run.error)
    last = run.rover.setpoints[-1]
    assert (last.vx, last.yaw_rate) == (0.0, 0.0) and abs(run.rover.motion[-1].v) < 0.01
    assert run.rover.state[0] == mavlink.ROVER_MODE_HOLD  # left as it found it: it had asked for GUIDED


# -- the predictor told a speed that was never sent --------------------------------------------------------


def test_what_is_sent_is_what_the_predictor_was_told_and_the_curvature_is_kept(tmp_path):
    """A vehicle that delivers half the speed asked: the mapping doubles the law's speed, which the
    speed limit then caps; both channels are scaled by the one factor, and the predictor's model
    is driven by exactly the setpoints that went out."""
    import csv

    slow = Response(speed_gain=0.5, yaw_gain=1.0)
    config = GatewayConfig(
        arm=True,
        duration=8.0,
        response=slow,
        predict=True,
        speed_max=0.45,
        pinned_time=10.0,
        speed_bias=False,  # what is sent is what the predictor was told (less no bias)
    )
    rover = replace(ROVER, response=slow)
    log_path = tmp_path / "run.csv"
    recorded: list[tuple[float, float, float]] = []

    def spy(gateway: Gateway) -> None:
        sent = gateway.pipeline.compensator.sent

        def recording(now: float, v: float, omega: float) -> tuple[float, float]:
            recorded.append((now, v, omega))
            return sent(now, v, omega)

        gateway.pipeline.compensator.sent = recording  # type: ignore[method-assign]

    run = simulate_gateway(make_plan("paper-circle"), config, rover, log_path=log_path, on_gateway=spy,
                           until=60.0)  # fmt: skip
    assert run.error is None and run.result.fault is None, (run.error, run.result)
    moving = [s for s in run.rover.setpoints if s.vx != 0.0]
    assert len(moving) > 100
    # on a response with equal channels nothing is held back: the setpoints are the commands told
    told = [(v, -omega) for _, v, omega in recorded if v != 0.0]
    flat = [x for s in moving for x in (s.vx, s.yaw_rate)]
    assert flat == pytest.approx([x for pair in told for x in pair], rel=1e-6)  # float32 on the wire
    assert max(abs(s.vx) for s in moving) == pytest.approx(0.45)  # the cap acted on the doubled speed
    with log_path.open() as stream:
        rows = [r for r in csv.DictReader(stream) if r["state"] == "tracking"]
    capped = [r for r in rows if abs(float(r["v_sp"])) >= 0.45 - 1e-12 and abs(float(r["omega_cmd"])) > 1e-3]
    assert capped
    for r in capped:  # one factor on both channels: the mapped command's curvature (law's, doubled speed)
        v_law, omega_law = float(r["v_cmd"]), float(r["omega_cmd"])
        curvature = omega_law / (v_law / slow.speed_gain)
        assert -float(r["yaw_rate_sp"]) / float(r["v_sp"]) == pytest.approx(curvature, rel=1e-6)


# -- an older pose replacing the newest one ---------------------------------------------------------------


def test_delayed_duplicates_of_poses_change_nothing():
    def duplicate(data: bytes, now: float) -> list[tuple[float, bytes]]:
        kinds = {m.get_type() for m in _messages(data)}  # type: ignore[attr-defined]
        if kinds & {"LOCAL_POSITION_NED", "ATTITUDE"}:
            return [(0.0, data), (0.3, data)]  # the same pose again, 0.3 s later (a second route)
        return [(0.0, data)]

    config = GatewayConfig(arm=True, duration=10.0)
    clean = simulate_gateway(ROUTE, config, ROVER, until=60.0)
    doubled = simulate_gateway(ROUTE, config, ROVER, downlink=duplicate, until=60.0)
    assert doubled.error is None and doubled.result.old_poses > 400
    assert [(s.time, s.vx, s.yaw_rate) for s in doubled.rover.setpoints] == [
        (s.time, s.vx, s.yaw_rate) for s in clean.rover.setpoints
    ]


# -- staleness judged only by arrival; no TIMESYNC in the gateway -------------------------------------------


def test_poses_that_arrive_regularly_but_late_are_stale_on_the_vehicles_clock():
    """From 5 s on, every message from the rover is held 0.7 s (a buffering radio): they keep arriving
    at the stream's rate, so by arrival the pose is always fresh; on the vehicle's clock it is 0.7 s old."""
    uplink = Tap()

    def late(data: bytes, now: float) -> list[tuple[float, bytes]] | None:
        return [(0.7, data)] if now >= 5.0 else None

    config = GatewayConfig(arm=True, duration=20.0)
    run = simulate_gateway(ROUTE, config, ROVER, uplink=uplink, downlink=late, until=12.0)
    assert "TIMESYNC" in uplink.kinds()  # the gateway measures the vehicle's clock
    assert run.gateway.status.state == "stopped: pose stale"
    after = [s for s in run.rover.setpoints if s.time > 5.0 + 0.7 + 0.6]
    assert after and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in after)


# -- the rate request never answered ---------------------------------------------------------------------


def test_the_control_rate_follows_the_measured_pose_rate_when_no_rate_request_is_answered(caplog):
    import logging

    caplog.set_level(logging.WARNING, logger="agvfmu")
    no_rate_requests = Tap(drop=lambda m: m.get_type() == "COMMAND_LONG"
                           and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)  # fmt: skip
    rover = replace(ROVER, stream_rate=10.0)
    run = simulate_gateway(ROUTE, GatewayConfig(arm=True, duration=8.0), rover, uplink=no_rate_requests,
                           until=60.0)  # fmt: skip
    assert run.error is None and run.result.reason == "tracked 8 s"
    assert run.result.pose_rate is None and run.result.control_rate == pytest.approx(10.0)
    assert any("measured (no rate request was answered)" in r.getMessage() for r in caplog.records)
    moving = [s for s in run.rover.setpoints if s.vx != 0.0]
    span = moving[-1].time - moving[0].time
    assert len(moving) / span == pytest.approx(10.0, rel=0.05)  # a setpoint per pose, not 25 Hz


# -- the README's field workflow stalled (identify at 40 Hz, then the gateway at 25 Hz) -----------------------


def test_after_identify_the_gateway_engages_on_the_same_rover_within_two_seconds():
    with SimWorld() as world:
        rover, end = world.rover(ROVER)
        identifier = Identifier(world.link(end), IdentifyConfig(arm=True))
        recording, error = world.run(identifier.run, "identify", until=120.0)
        assert error is None and identifier.pose_rate == 40.0
        gateway = Gateway(
            world.link(end), ROUTE, InProcessLaw(ROUTE.scenario), GatewayConfig(arm=True, duration=4.0)
        )
        started = world.clock.monotonic()
        engaged_at: list[float] = []
        original = gateway._engage

        def engage(*args: object) -> None:
            engaged_at.append(world.clock.monotonic())
            original(*args)  # type: ignore[arg-type]

        gateway._engage = engage  # type: ignore[method-assign]
        result, error = world.run(gateway.run, "gateway", until=started + 60.0)
        assert error is None and result.reason == "tracked 4 s" and result.pose_rate == 25.0
        assert engaged_at and engaged_at[0] - started < 2.0, engaged_at


# -- a forged signed packet made the vehicle's genuine messages "old" ----------------------------------------


def test_a_forged_packet_with_a_later_timestamp_changes_nothing(tmp_path):
    """Before each genuine signed datagram of the rover, a forgery of its own stream (its link id,
    system and component, a timestamp a day later, a signature by another key). pymavlink records a
    stream's timestamp before it checks the signature: one forgery then made every genuine message
    "old" and the gateway lost its vehicle."""
    key = bytes(range(32))
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(1, 33))  # not the key
    signer.signing.sign_outgoing = True
    forged = 0

    def forge(data: bytes, now: float) -> list[tuple[float, bytes]]:
        nonlocal forged
        if len(data) < 13 or not data[2] & mavlink.MAVLINK_IFLAG_SIGNED:
            return [(0.0, data)]
        low, high = struct.unpack("<IH", data[-12:-6])
        signer.signing.link_id = data[-13]  # the rover's own stream
        signer.signing.timestamp = low + (high << 32) + 86_400 * 100_000
        forged += 1
        fake = bytes(mavlink.MAVLink_heartbeat_message(10, 3, 0, 4, 4, 3).pack(signer))
        return [(0.0, fake), (0.0, data)]

    config = GatewayConfig(arm=True, duration=6.0)
    clean = simulate_gateway(LINE, config, ROVER, signing_key=key, until=60.0)
    attacked = simulate_gateway(LINE, config, ROVER, signing_key=key, downlink=forge, until=60.0)
    assert clean.error is None and attacked.error is None, (clean.error, attacked.error)
    assert forged > 100 and attacked.result.counters["bad_signature"] == forged
    assert attacked.result.reason == "tracked 6 s"
    assert [(s.time, s.vx) for s in attacked.rover.setpoints] == [
        (s.time, s.vx) for s in clean.rover.setpoints
    ]


def test_a_link_key_must_be_32_bytes():
    with pytest.raises(LinkError):
        Link("udpin:127.0.0.1:0", 1, 191, signing_key=b"short")


# -- a telemetry link slower than the one the vehicle was identified over ---------------------------------


def _route_error(log_path, settle: float = 8.0, unlogged_delay: float = 0.0) -> float:
    """The largest distance (m) from a measured pose to the reference at its own instant, after
    ``settle`` s: the log's ``error_pose``, or, for a gateway that did not know ``unlogged_delay``
    s of the pose's delivery, the reference that much earlier (interpolated from the log's)."""
    import csv

    import numpy as np

    with log_path.open() as stream:
        rows = [r for r in csv.DictReader(stream) if r["state"] == "tracking"]
    column = {
        k: np.array([float(r[k]) for r in rows])
        for k in ("time", "time_pose", "x_ref", "y_ref", "x", "y", "error_pose")
    }
    if unlogged_delay == 0.0:
        return float(np.max(column["error_pose"][column["time_pose"] > settle]))
    when = column["time_pose"] - unlogged_delay
    x_ref = np.interp(when, column["time"], column["x_ref"])
    y_ref = np.interp(when, column["time"], column["y_ref"])
    error = np.hypot(column["x"] - x_ref, column["y"] - y_ref)
    return float(np.max(error[when > settle]))


def test_a_slower_link_than_the_vehicle_files_is_measured_and_predicted_over(tmp_path, caplog):
    """200 ms each way between gateway and rover (a radio), the vehicle file identified over a
    link without it: the gateway measures the poses' delivery on the vehicle's clock (TIMESYNC)
    and predicts over the difference, each way; told nothing (the file's delays only) it tracks
    several times worse."""
    import logging

    caplog.set_level(logging.INFO, logger="agvfmu")
    response = Response(speed_dead_time=0.1, speed_lag=0.1, accel_max=1.0, yaw_dead_time=0.05, yaw_lag=0.05)
    rover = replace(ROVER, response=response)
    config = GatewayConfig(arm=True, duration=24.0, response=response, predict=True)

    def late(data: bytes, now: float) -> list[tuple[float, bytes]]:
        return [(0.2, data)]

    def run(name, delayed, told=True):
        log_path = tmp_path / f"{name}.csv"
        hook = None if told else (lambda gateway: setattr(gateway, "_link_delay", lambda: 0.0))
        wires = {"uplink": late, "downlink": late} if delayed else {}
        done = simulate_gateway(ROUTE, config, rover, log_path=log_path, on_gateway=hook, until=80.0, **wires)
        assert done.error is None and done.result.fault is None, (done.error, done.result)
        return _route_error(log_path, unlogged_delay=0.0 if told or not delayed else 0.2)

    direct = run("direct", False)
    measured = run("measured", True)
    said = [r.getMessage() for r in caplog.records if "the link delivers poses" in r.getMessage()]
    assert len(said) == 1 and "predicting over 200 ms more each way" in said[0], said
    unknown = run("unknown", True, told=False)
    assert measured < 0.5 * unknown  # the link's delay predicted over
    assert measured < 2.0 * direct + 0.01  # close to the run without the radio
    print(f"route: direct {100 * direct:.2f} cm, 200 ms each way {100 * measured:.2f} cm "
          f"(told nothing: {100 * unknown:.2f} cm)")  # fmt: skip


@pytest.mark.parametrize("bias", [0.03, -0.02])
def test_a_rover_reporting_its_speed_off_its_poses_is_asked_the_bias_less(tmp_path, bias):
    """Rover's speed loop closes on the velocity it reports, which on SITL runs -1 to +2.5 cm/s off
    the pose's own (issue 17): the law alone then holds the along-track error the bias needs
    (bias / k2, 7 cm at 3 cm/s with the field gains); the gateway learns the bias from the poses
    and asks that much less."""
    import csv

    rover = replace(ROVER, velocity_bias=bias)
    plan = make_plan("line v=0.5", None, FIELD_GAINS)
    errors = {}
    for on in (False, True):
        log = tmp_path / f"bias-{on}.csv"
        config = GatewayConfig(arm=True, duration=24.0, response=rover.response, predict=False, speed_bias=on)
        run = simulate_gateway(plan, config, rover, log_path=log, until=60.0)
        assert run.error is None and run.result.fault is None, (run.error, run.result)
        with log.open() as stream:
            rows = [
                r for r in csv.DictReader(stream) if r["state"] == "tracking" and float(r["time"]) >= 20.0
            ]
        errors[on] = max(float(r["error_pose"]) for r in rows)
        if on:
            sent = [float(r["v_sp"]) for r in rows[-25:]]
            assert sum(sent) / len(sent) == pytest.approx((0.5 - bias) / rover.response.speed_gain, abs=0.004)
    assert errors[False] > 0.5 * abs(bias) / FIELD_GAINS.k2
    assert errors[True] < 0.1 * errors[False]
