"""The gateway's defaults on a field family of vehicles, as a user runs it: two processes over loopback TCP.

No gains and no vehicle file are given: the gateway drives each simulated rover (the field
family of :data:`agvfmu.tools.bench.field.FAMILY`: dead times 0 to 0.35 s, lags 0 to 0.3 s, 0.5
to 2 m/s^2, unequal channels, under-delivery, the car-like frame) with its field gains. None may
diverge or be stopped, and each stays below the bound measured for it (with a margin for a
loaded machine). The errors are the vehicle's own, read back from the flight log.
"""

from __future__ import annotations

import math

import pytest

from agvfmu.tools.bench.field import FAMILY, FieldCase, rover_options, run_cases

TRAJECTORIES = {"paper-circle": (20.0, 10.0), "warehouse-route": (34.0, 8.0)}

# max position error after convergence (10 s on the circle, 8 s on the route), m: measured on this
# machine with the field gains (README table), with a margin for a loaded machine; the car-like
# rover is the one the unicycle law cannot serve without knowing it (at 0.2 m/s it turns at a
# fifth of the yaw rate asked: `--vehicle` fixes that, see test_mavlink_pipeline.py)
BOUNDS = {
    ("paper-circle", "ackermann"): 0.50,  # measured 37.5 cm
    ("paper-circle", None): 0.10,  # measured 5.6-7.0 cm
    ("warehouse-route", "ackermann"): 0.35,  # measured 21.2 cm
    ("warehouse-route", None): 0.40,  # measured 1.0-30.0 cm (the slowest member: 0.35 s dead, 0.3 s lags)
}


def _bound(trajectory: str, name: str) -> float:
    return BOUNDS.get((trajectory, name), BOUNDS[(trajectory, None)])


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("field")
    cases = [
        FieldCase(name, trajectory, duration, settle, rover_options(response, folder, name))
        for trajectory, (duration, settle) in TRAJECTORIES.items()
        for name, response in FAMILY.items()
    ]
    return run_cases(cases, folder, jobs=8)


def test_the_family_is_at_least_eight_responses_with_a_car_like_one():
    assert len(FAMILY) >= 8 and "ackermann" in FAMILY


def test_default_run_tracks_every_member_without_diverging(outcomes):
    table = []
    for o in outcomes:
        c = o.case
        table.append(f"{c.trajectory:16} {c.name:24} {o.max_error * 100:7.2f} cm  {o.reason}")
    print("\n".join(table))
    for o in outcomes:
        c = o.case
        assert o.returncode == 0 and o.reason.startswith(f"tracked {c.duration:g} s"), (c, o.stderr[-2000:])
        assert o.rows > 100 and math.isfinite(o.max_error)
        assert o.max_error < _bound(c.trajectory, c.name), (c.trajectory, c.name, o.max_error)
        assert "vehicle HOLD" in o.reason  # it put the vehicle back in HOLD


def test_default_commands_are_the_law_with_the_field_gains(outcomes):
    """Every tracking row of a default run is agvfmu.core.track with FIELD_GAINS (not the scenario's)."""
    import numpy as np

    from agvfmu.core import ReferenceSample, Vehicle, body_velocity, track
    from agvfmu.core.params import FIELD_GAINS, PAPER_CIRCLE_GAINS

    assert FIELD_GAINS != PAPER_CIRCLE_GAINS
    log = next(o.log for o in outcomes if o.case.trajectory == "paper-circle" and o.case.name == "ideal")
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
