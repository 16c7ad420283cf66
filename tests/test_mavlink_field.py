"""The gateway's defaults on a field family of vehicles, in simulated time, and one run as a user runs it.

No gains and no vehicle file are given: the gateway drives each simulated rover (the field
family of :data:`agvfmu.tools.bench.field.FAMILY`: dead times 0 to 0.35 s, lags 0 to 0.3 s, 0.5
to 2 m/s^2, unequal channels, under-delivery, the car-like frame) with its field gains, the
configuration ``agvfmu gateway --arm`` makes, against ``agvfmu simrover --ready-delay 0.5`` of
that response, joined by in-memory MAVLink 2 in simulated time (:mod:`tests.helpers.simulated`).
None may diverge or be stopped, and each stays within 10 % of the error measured for it (the
runs are deterministic). The errors are the vehicle's own, read back from the flight log. One
member also runs as two real processes over loopback TCP (``realtime``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvfmu.core import ReferenceSample, Vehicle, body_velocity, track
from agvfmu.core.params import FIELD_GAINS, PAPER_CIRCLE_GAINS
from agvfmu.tools.bench.field import FAMILY, FieldCase, rover_options, run_case
from tests.helpers.simulated import SimCase, run_cases

TRAJECTORIES = {"paper-circle": (20.0, 10.0), "warehouse-route": (34.0, 8.0)}

# max position error after convergence (10 s on the circle, 8 s on the route), cm, measured in
# simulated time with the field gains (the README's loopback table gives the same to 0.1 cm); the
# car-like rover is the one the unicycle law cannot serve without knowing it (at 0.2 m/s it turns
# at a fifth of the yaw rate asked: `--vehicle` fixes that, see test_mavlink_pipeline.py)
MEASURED = {
    ("paper-circle", "skid (DESIGN §8)"): 6.00,
    ("paper-circle", "ideal"): 5.59,
    ("paper-circle", "slow 0.35 s, lag 0.3 s"): 7.03,
    ("paper-circle", "0.35 s, 0.5 m/s^2"): 6.14,
    ("paper-circle", "lag 0.3 s, 2 m/s^2"): 6.15,
    ("paper-circle", "yaw slower than speed"): 5.75,
    ("paper-circle", "0.9 speed, 0.8 yaw"): 5.71,
    ("paper-circle", "ackermann"): 37.54,
    ("warehouse-route", "skid (DESIGN §8)"): 14.65,
    ("warehouse-route", "ideal"): 1.02,
    ("warehouse-route", "slow 0.35 s, lag 0.3 s"): 30.45,
    ("warehouse-route", "0.35 s, 0.5 m/s^2"): 15.34,
    ("warehouse-route", "lag 0.3 s, 2 m/s^2"): 15.83,
    ("warehouse-route", "yaw slower than speed"): 8.80,
    ("warehouse-route", "0.9 speed, 0.8 yaw"): 13.22,
    ("warehouse-route", "ackermann"): 21.21,
}
RATE = 25.0  # Hz, the gateway's default control rate: one tracking row per period


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("field")
    cases = [
        SimCase(name, trajectory, duration, settle, response)
        for trajectory, (duration, settle) in TRAJECTORIES.items()
        for name, response in FAMILY.items()
    ]
    return run_cases(cases, folder)


def test_the_family_is_at_least_eight_responses_with_a_car_like_one():
    assert len(FAMILY) >= 8 and "ackermann" in FAMILY
    assert {name for _, name in MEASURED} == set(FAMILY)


def test_default_run_tracks_every_member_without_diverging(outcomes):
    print("\n".join(f"{o.case.trajectory:16} {o.case.name:24} {o.max_error * 100:7.2f} cm  rms "
                    f"{o.rms_error * 100:6.2f} cm  {o.reason}  ({o.wall_time:.1f} s wall)" for o in outcomes))  # fmt: skip
    for o in outcomes:
        c = o.case
        assert o.error is None and o.fault is None, (c, o.error, o.fault)
        assert o.reason == f"tracked {c.duration:g} s" and o.engaged, (c, o.reason)
        assert o.left_in == "HOLD"  # it put the vehicle back in HOLD
        # one tracking row per control period after the settling time, none missed
        assert abs(o.rows - RATE * (c.duration - c.settle)) <= 1 and math.isfinite(o.max_error)
        bound = 1.1 * MEASURED[(c.trajectory, c.name)] / 100.0
        assert o.max_error < bound, (c.trajectory, c.name, o.max_error)


def assert_the_law_with_the_field_gains(log):
    """Every tracking row (every 7th) is agvfmu.core.track with FIELD_GAINS (not the scenario's)."""
    assert FIELD_GAINS != PAPER_CIRCLE_GAINS
    vehicle = Vehicle(0.1, 0.5)
    tracking = np.flatnonzero(log["state"] == "tracking")
    assert tracking.size > 100
    for i in tracking[::7]:
        keys = ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
        reference = ReferenceSample(*(log[k][i] for k in keys))
        out = track(reference, log["x_law"][i], log["y_law"][i], log["theta_law"][i], FIELD_GAINS, vehicle)
        v, omega = body_velocity(out.omega_left, out.omega_right, vehicle)
        limited = abs(log["v_sp"][i]) < abs(v) - 1e-9  # the vehicle's limits scale both alike
        if not limited:
            np.testing.assert_allclose([log["v_sp"][i], log["yaw_rate_sp"][i]], [v, -omega], atol=1e-9)
        np.testing.assert_allclose([log["x_e"][i], log["y_e"][i]], [out.x_e, out.y_e], atol=1e-12)


def test_default_commands_are_the_law_with_the_field_gains(outcomes):
    # the simulated runs take the command's configuration from tests/helpers/simulated.py; that the
    # command itself defaults to the field gains is checked on the real-time run below
    assert_the_law_with_the_field_gains(
        next(o.log for o in outcomes if o.case.trajectory == "paper-circle" and o.case.name == "ideal")
    )


@pytest.mark.realtime
@pytest.mark.slow
def test_one_member_over_two_processes_as_a_user_runs_it(tmp_path):
    """``agvfmu simrover`` and ``agvfmu gateway`` over loopback TCP in real time: the same figure."""
    name, trajectory = "skid (DESIGN §8)", "paper-circle"
    duration, settle = TRAJECTORIES[trajectory]
    case = FieldCase(name, trajectory, duration, settle, rover_options(FAMILY[name], tmp_path, "skid"))
    o = run_case(case, tmp_path)
    simulated = MEASURED[(trajectory, name)]
    print(
        f"{trajectory} {name}: {o.max_error * 100:.2f} cm over loopback, {simulated:.2f} cm in simulated time"
    )
    assert o.returncode == 0 and o.reason.startswith(f"tracked {duration:g} s"), o.stderr[-2000:]
    assert "vehicle HOLD" in o.reason
    assert o.rows > 100 and o.max_error < 0.10  # the loopback bound: a margin for a loaded machine
    assert_the_law_with_the_field_gains(o.log)  # the command's default gains
