"""ArduPilot Rover SITL answers setpoints as the response model says, and identify's fit finds it.

Real time (SITL at speed-up 1), plain MAVLink setpoints (:func:`agvfmu.tools.bench.sitl.step_test`).
What is asserted is what the step tests of issue 17 measured on this machine, with margins: the
turn rate ramps at ATC_STR_ACC_MAX (2.09 rad/s^2; measured 2.1-2.6 on 0.1 s slopes) to the rate
asked, the reported yaw rate lags the heading (0.06 s), the speed overshoots after a step
(ATC_SPEED_I), and on the proposed excitation identify's fit finds the yaw ramp and the car's
turning circle (SITL: 1.8 m, a 0.9 m radius; found 0.876 m). SITL on a loaded machine can fall
behind real time; a run it fell behind in is driven again (once), as the bench does.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agvfmu.sim.identification import identify_response
from agvfmu.tools.bench.sitl import (
    YAW_STEPS_IN_PLACE,
    Step,
    proposed_excitation,
    sitl_vehicle,
    step_figures,
    step_test,
)

pytestmark = pytest.mark.sitl


def _steady(test) -> bool:
    """SITL kept real time: the poses' delays against its TIMESYNC'd clock stayed under 50 ms (loopback)."""
    rec = test.recording
    delays = np.array([p.arrival for p in rec.poses]) - rec.measured_at()
    return float(np.percentile(delays, 95)) < 0.05 and float(np.percentile(delays, 5)) > -0.05


def _driven(tmp_path, model, steps):
    for attempt in range(2):
        with sitl_vehicle(tmp_path / f"{model}-{attempt}", model=model) as vehicle:
            test = step_test(vehicle.url, steps, model=model)
        if _steady(test):
            return test
    pytest.fail("SITL fell behind real time twice (the machine is too loaded to measure)")


def test_the_turn_rate_ramps_at_the_steering_acceleration_limit_to_the_rate_asked(tmp_path):
    test = _driven(tmp_path, "rover-skid", YAW_STEPS_IN_PLACE)
    assert test.params["ATC_STR_ACC_MAX"] == 120.0 and test.params["ATC_STR_RAT_MAX"] == 120.0
    yaw = [f for f in step_figures(test) if f.channel == "yaw"]
    assert len(yaw) >= 5
    for f in yaw:
        assert f.delivery == pytest.approx(1.0, abs=0.03), f  # a ramp to the rate asked, not a gain
        assert 1.9 < f.slope < 2.9, f  # ATC_STR_ACC_MAX, 2.09 rad/s^2 (plus the P term's push)
    big = next(f for f in yaw if f.asked - f.before == pytest.approx(2.0))
    assert big.rise == pytest.approx(0.8 * 2.0 / math.radians(120.0), rel=0.2)  # 10-90 % of a ramp
    reported = test.recording
    theta = np.unwrap([p.theta for p in reported.poses])
    t = reported.measured_at()
    omega = np.array([p.omega for p in reported.poses])
    pose_rate = np.gradient(theta, t)
    lags = np.arange(0.0, 0.12, 0.005)
    misfit = [float(np.mean((np.interp(t + lag, t, omega) - pose_rate) ** 2)) for lag in lags]
    assert 0.03 <= lags[int(np.argmin(misfit))] <= 0.09  # the gyro's yaw rate lags the heading


def test_the_speed_overshoots_after_a_step_and_settles(tmp_path):
    steps = (Step(1.0, 0.0, 0.0), Step(5.0, 0.5, 0.0), Step(2.0, 0.0, 0.0))
    test = _driven(tmp_path, "rover-skid", steps)
    (up, _) = [f for f in step_figures(test, tail=1.0) if f.channel == "speed"]
    assert 0.02 < up.overshoot < 0.2  # ATC_SPEED_I's trim, wound up by the ramp's lag
    assert up.held == pytest.approx(0.5, abs=0.03)
    assert 0.8 < up.slope < 1.25  # ATC_ACCEL_MAX 1 m/s^2


def test_identify_finds_the_cars_yaw_ramp_and_turning_circle_on_the_proposed_excitation(tmp_path):
    steps = proposed_excitation(0.5, 1.0, True, math.radians(120.0))
    test = _driven(tmp_path, "rover", steps)
    found = identify_response(dataclasses.replace(test.recording, car_like=True, space=4.0))
    r = found.response
    assert r.turn_radius_min == pytest.approx(0.9, abs=0.07)  # SITL's turning circle of 1.8 m
    assert r.yaw_accel_max == pytest.approx(math.radians(120.0), rel=0.12)
    assert r.yaw_full_speed == pytest.approx(1.0, rel=0.1) and r.speed_gain == pytest.approx(1.0, abs=0.05)
    assert r.speed_trim_time > 0.3  # the car's speed overshoots by 15-30 % and trims back
    assert found.yaw_rate_report_lag == pytest.approx(0.06, abs=0.02)
