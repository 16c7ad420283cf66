"""The gateway as a library against the simulated rover, in simulated time (an in-memory MAVLink
link on a SimClock): arming through refusals, the stream-rate fallback, absolute placement, the
vehicle's limits and the stop on an exception."""

import csv
import logging
import math

import numpy as np

from agvfmu.core import Response
from agvfmu.mavlink.control import InProcessLaw
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SimRoverOptions
from agvfmu.mavlink.simrun import simulate_gateway

_RESPONSE = Response(speed_dead_time=0.1, yaw_dead_time=0.1, speed_lag=0.05, yaw_lag=0.05)


def test_gateway_arms_falls_back_to_an_accepted_rate_and_respects_limits(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="agvfmu")
    options = SimRoverOptions(ready_delay=2.0, wp_speed=0.4, response=_RESPONSE, north=3.0, east=-2.0)
    plan = make_plan("line v=0.3")  # starts at the local origin, heading east
    # 3.6 m from the reference at the start: the run drives there at its limits for over a second
    config = GatewayConfig(
        rate=50.0, duration=3.0, arm=True, absolute=True, yaw_rate_max=0.8, pinned_time=10.0
    )
    log_path = tmp_path / "gateway.csv"
    run = simulate_gateway(plan, config, options, log_path=log_path, until=30.0)
    assert run.error is None
    result, rover = run.result, run.rover
    assert result.reason == "tracked 3 s" and result.engaged
    # 50 Hz was DENIED (the rover's maximum is 40 Hz), 40 Hz accepted
    assert result.pose_rate == 40.0
    assert any("refused LOCAL_POSITION_NED at 50 Hz" in r.getMessage() for r in caplog.records)
    # arming was refused until the rover was ready, and the reason was shown
    # the control rate was lowered to it, with one line saying so
    lowered = [r for r in caplog.records if r.getMessage().startswith("control rate lowered")]
    assert len(lowered) == 1 and "from 50 Hz to 40 Hz" in lowered[0].getMessage()
    assert result.control_rate == 40.0
    tracking_ticks = [s for s in rover.setpoints if s.acted_on]
    span = tracking_ticks[-1].time - tracking_ticks[0].time
    assert len(tracking_ticks) / span < 40.0 * 1.1  # not 50 Hz: no repeated setpoints between poses
    # arming was refused until the rover was ready, each refusal with the reason the rover gave
    # after its COMMAND_ACK (the first one too, when no text had come before it)
    refusals = [r.getMessage() for r in caplog.records if r.getMessage().startswith("vehicle refused arming")]
    assert refusals and all(m.endswith(": Arm: EKF3 waiting for GPS config data") for m in refusals)
    assert abs(result.speed_max - 0.4) < 1e-7  # WP_SPEED read from the vehicle (a float32 parameter)
    cap = result.speed_max
    with log_path.open() as stream:
        rows = [r for r in csv.DictReader(stream) if r["state"] == "tracking"]
    first = rows[0]
    # absolute: the reference is where the scenario says (local origin), the vehicle at (east -2, north 3)
    assert math.hypot(float(first["x_ref"]), float(first["y_ref"])) < 0.05
    assert (float(first["x"]), float(first["y"])) == (-2.0, 3.0)
    v = np.array([float(r["v_sp"]) for r in rows])
    yaw_rate = np.array([float(r["yaw_rate_sp"]) for r in rows])
    v_law = np.array([float(r["v_cmd"]) for r in rows])
    assert np.all(np.abs(v) <= cap + 1e-12) and np.all(np.abs(yaw_rate) <= 0.8 + 1e-12)
    assert np.abs(v_law).max() > cap  # the law asked for more: the limits acted
    limited = (np.abs(v) >= cap - 1e-12) | (np.abs(yaw_rate) >= 0.8 - 1e-12)
    assert limited.any()
    # one factor for both: the curvature the law asked for is kept
    omega_law = np.array([float(r["omega_cmd"]) for r in rows])
    sel = limited & (np.abs(v) > 1e-3)
    np.testing.assert_allclose(-yaw_rate[sel] / v[sel], omega_law[sel] / v_law[sel], rtol=1e-9)
    assert rover.setpoints[-1].vx == 0.0


class FailingLaw(InProcessLaw):
    """The in-process law, failing on its 30th evaluation (an FMU or a bug could)."""

    calls = 0

    def __call__(self, reference, pose):
        self.calls += 1
        if self.calls == 30:
            raise RuntimeError("law failed")
        return super().__call__(reference, pose)


def test_an_exception_in_the_loop_sends_a_stop_first(tmp_path):
    options = SimRoverOptions(ready_delay=0.2, response=_RESPONSE)
    plan = make_plan("line v=0.4")
    log_path = tmp_path / "gateway.csv"
    config = GatewayConfig(duration=10.0, arm=True)
    run = simulate_gateway(
        plan, config, options, law=FailingLaw(plan.scenario), log_path=log_path, until=30.0, after=1.0
    )
    assert isinstance(run.error, RuntimeError) and str(run.error) == "law failed"
    rover = run.rover
    moving = [s for s in rover.setpoints if s.vx != 0.0]
    assert len(moving) == 29  # the evaluations before the failure
    after = [s for s in rover.setpoints if s.time > moving[-1].time]
    assert after and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in after)
    assert abs(rover.motion[-1].v) < 0.01
    with log_path.open() as stream:
        assert list(csv.DictReader(stream))[-1]["state"] == "stopped: error: law failed"
