"""End to end in simulated time: the simulated rover (dead time, lag, acceleration limit of
DESIGN §8) and the gateway configured as ``agvfmu gateway --trajectory T --duration D --arm
--gains FILE --log FILE`` configures it, over an in-memory MAVLink 2 stream (TCP-like).

Gains: the paper's (k3 = 25, k4 = 5) destabilise a vehicle with 0.25 s dead time; these runs
use gains given in a scenario file through ``--gains``, as the tuner delivers them. The command
itself over loopback TCP is tests/test_mavlink_realtime.py's.
"""

import csv
import logging
import math
import random

import numpy as np
import pytest

from agvfmu.core import Gains, ReferenceSample, Vehicle, body_velocity, track
from agvfmu.core.params import FIELD_GAINS as DEFAULT_GAINS
from agvfmu.mavlink.ardupilot import HOLD
from agvfmu.mavlink.control import InProcessLaw
from agvfmu.mavlink.gateway import Gateway, GatewayConfig
from agvfmu.mavlink.identify import Identifier, IdentifyConfig
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.safety import FINAL_STOP_SETPOINTS
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from agvfmu.mavlink.simrun import SimWorld, simulate_gateway

FIELD_GAINS = Gains(k1=0.5, k2=1.0, k3=4.0, k4=3.0)
ROVER = SimRoverOptions(ready_delay=1.0, response=SKID_STEER, north=3.0, east=-2.0, yaw=0.7)


def write_gains(path):
    g = FIELD_GAINS
    path.write_text(f'name = "field"\n[tracker]\nk1 = {g.k1}\nk2 = {g.k2}\nk3 = {g.k3}\nk4 = {g.k4}\n')
    return path


def read_log(path):
    with path.open() as stream:
        rows = list(csv.DictReader(stream))
    numeric = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "state"}
    numeric["state"] = np.array([r["state"] for r in rows])
    return numeric


def check_commands_are_the_law(log, vehicle=Vehicle(0.1, 0.5)):
    """Every tracking row's command is agvfmu.core.track of its reference and pose."""
    tracking = np.flatnonzero(log["state"] == "tracking")
    assert tracking.size > 0
    for i in tracking:
        ref = ReferenceSample(
            *(
                log[k][i]
                for k in ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
            )
        )
        out = track(ref, log["x"][i], log["y"][i], log["theta"][i], FIELD_GAINS, vehicle)
        v, omega = body_velocity(out.omega_left, out.omega_right, vehicle)
        np.testing.assert_allclose(
            [out.x_e, out.y_e, out.theta_e], [log["x_e"][i], log["y_e"][i], log["theta_e"][i]], atol=1e-12
        )
        np.testing.assert_allclose([log["v_sp"][i], log["yaw_rate_sp"][i]], [v, -omega], atol=1e-9)


def run_e2e(tmp_path, trajectory, duration):
    log_path = tmp_path / "gateway.csv"
    plan = make_plan(trajectory, write_gains(tmp_path / "gains.toml"), DEFAULT_GAINS)
    config = GatewayConfig(duration=duration, arm=True)
    run = simulate_gateway(
        plan, config, ROVER, log_path=log_path, datagrams=False, until=duration + 40.0, after=1.5
    )  # after: the vehicle brakes on the gateway's final stop
    assert run.error is None, run.error
    return run.rover, read_log(log_path), run.result


@pytest.mark.parametrize(
    "trajectory, duration, settle, bound",
    # bounds: 10 % above the errors measured in simulated time on the simrover's skid steer (SITL's
    # as measured), 2.00 cm and 2.67 cm
    [("paper-circle", 18.0, 10.0, 0.022), ("warehouse-route", 24.0, 8.0, 0.029)],
)
def test_gateway_drives_the_simulated_rover_along_the_reference(
    tmp_path, caplog, trajectory, duration, settle, bound
):
    caplog.set_level(logging.INFO, logger="agvfmu")
    rover, log, result = run_e2e(tmp_path, trajectory, duration)
    assert result.engaged and result.reason == f"tracked {duration:g} s"
    assert result.pose_rate == 25.0  # asked for at the control rate and accepted
    assert result.speed_max == pytest.approx(ROVER.wp_speed)  # WP_SPEED read from the vehicle
    assert "vehicle says: Throttle armed" in [r.getMessage() for r in caplog.records]

    tracking = log["state"] == "tracking"
    t = log["time"][tracking]
    error = np.hypot(log["x_e"], log["y_e"])[tracking]
    # it starts with exactly the scenario's initial tracking error (placed relative to the vehicle)
    from agvfmu.core import tracking_error
    from agvfmu.sim.scenarios import load_scenario

    s = load_scenario(trajectory)
    r0 = s.make_reference().sample(0.0)
    e0 = tracking_error(s.plant["x0"], s.plant["y0"], s.plant["theta0"], r0.x, r0.y, r0.theta)
    assert log["x_e"][tracking][0] == pytest.approx(e0.x_e, abs=0.01)
    assert log["y_e"][tracking][0] == pytest.approx(e0.y_e, abs=0.01)
    # the reference's clock is the monotonic clock of the poses' arrival while tracking
    pose_time = (log["wall_time"] - log["pose_age"])[tracking]
    np.testing.assert_allclose(t - t[0], pose_time - pose_time[0], atol=1e-9)
    after = error[t > settle]
    print(
        f"{trajectory}: max position error after {settle:g} s: {after.max() * 100:.2f} cm "
        f"(rms {np.sqrt(np.mean(after**2)) * 100:.2f} cm), max |theta_e| {np.abs(log['theta_e'][tracking][t > settle]).max():.3f} rad"
    )
    assert after.max() < bound
    check_commands_are_the_law(log)

    # what the rover received: velocity + yaw-rate setpoints it acted on, then the final stop
    acted = [s for s in rover.setpoints if s.acted_on]
    assert len(acted) == tracking.sum() + FINAL_STOP_SETPOINTS  # every tracking row's, and the stop's
    # velocity + yaw rate in the body frame: mask 0x5C7, MAV_FRAME_BODY_NED (8), as decoded by the rover
    assert {(s.type_mask, s.frame) for s in rover.setpoints} == {(1479, 8)}
    assert rover.setpoints[-1].vx == 0.0 and rover.setpoints[-1].yaw_rate == 0.0
    assert rover.state == (HOLD, True)  # the gateway set GUIDED and armed: it leaves the vehicle in HOLD
    assert result.left_in == "HOLD"
    assert abs(rover.motion[-1].v) < 0.01 and abs(rover.motion[-1].omega) < 0.01  # it stopped
    # the rover's true pose, in the tracker frame, is what the gateway logged (NED round trip): the
    # pose of the physics tick that sent it (at no latency, it arrives at that tick's time)
    motion_t = np.array([m.time for m in rover.motion])
    for i in np.flatnonzero(tracking)[::50]:
        arrival = log["wall_time"][i] - log["pose_age"][i]
        m = rover.motion[int(np.searchsorted(motion_t, arrival + 1e-6)) - 1]
        assert abs(m.time - arrival) < 1e-6
        assert math.hypot(m.x - log["x"][i], m.y - log["y"][i]) < 1e-5
        assert abs(math.remainder(m.theta - log["theta"][i], math.tau)) < 1e-5


@pytest.mark.parametrize("phase", [0.001, 0.25, 0.5, 0.75, 0.999])
def test_after_identify_the_gateway_engages_within_two_heartbeats(tmp_path, phase):
    """The README's workflow on one simrover: ``identify`` (asks 40 Hz), then ``gateway`` (asks 25 Hz).

    The gateway knows the vehicle at its first HEARTBEAT (the rover's are 1 s apart: ``1 - phase`` s
    after it starts), and takes GUIDED from the mode change's ACCEPTED acknowledgement without
    waiting for the next HEARTBEAT; with the limits read and the rate granted it engages a few
    pose periods later, within 2 s whatever the phase. It stalled a minute on "pose stale" when the
    simrover kept the 40 Hz stream's slot index for the 25 Hz one, and took 1-2 s (the HEARTBEAT
    after the next) when it waited for a HEARTBEAT to show GUIDED.
    """
    log_path = tmp_path / "gateway.csv"
    with SimWorld() as world:
        rover, end = world.rover(SimRoverOptions(ready_delay=0.5), datagrams=False)
        identifier = Identifier(world.link(end), IdentifyConfig(arm=True))
        recording, error = world.run(identifier.run, "identify", until=120.0)
        assert error is None and recording is not None and identifier.pose_rate == 40.0
        world.clock.run(until=math.ceil(world.clock.monotonic()) + 1.0 + phase)  # HEARTBEATs: whole s
        while end.read():  # a new connection: nothing of the old one waiting in it
            pass
        plan = make_plan("warehouse-route", None, DEFAULT_GAINS)
        gateway = Gateway(world.link(end), plan, InProcessLaw(plan.scenario), GatewayConfig(duration=1.0, arm=True),
                          log_path)  # fmt: skip
        started = world.clock.monotonic()
        result, error = world.run(gateway.run, "gateway", until=started + 90.0)
    assert error is None and result.reason == "tracked 1 s" and result.pose_rate == 25.0
    log = read_log(log_path)
    engaged = log["wall_time"][log["state"] == "tracking"][0] - started
    first_heartbeat = 1.0 - phase
    assert first_heartbeat < engaged < first_heartbeat + 0.1, engaged


def test_a_stream_cut_anywhere_is_put_together_again(tmp_path):
    """TCP delivers bytes, not packets: every write of the rover arrives in up to three pieces, the
    later ones 0.5 ms after the first, cut at seeded random places, in order (a piece is never
    overtaken by the next write's). Nothing is lost or malformed."""
    rng = random.Random(16)
    written = []
    last = [0.0]  # simulated s at which the latest piece arrives

    def cut(data, now):
        written.append(len(data))
        cuts = sorted(rng.sample(range(1, len(data)), k=min(2, len(data) - 1)))
        pieces = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]
        out = []
        for i, piece in enumerate(pieces):
            last[0] = max(last[0], now + 0.0005 * bool(i))
            out.append((last[0] - now, piece))
        return out

    plan = make_plan("arc v=0.3 omega=0.2", write_gains(tmp_path / "gains.toml"), DEFAULT_GAINS)
    run = simulate_gateway(plan, GatewayConfig(duration=3.0, arm=True), ROVER, datagrams=False, downlink=cut)
    assert run.error is None and run.result.reason == "tracked 3 s"
    counters = run.result.counters
    assert counters["bad_data"] == 0 and counters["bad_datagrams"] == 0 and counters["unknown"] == 0
    # every message the rover wrote before the gateway's end was taken (the last ones may be under way)
    assert len(written) - 3 <= counters["messages"] <= len(written)
