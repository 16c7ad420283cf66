"""The command pipeline stage by stage, and the gateway's command path, without sockets."""

from __future__ import annotations

import math

import pytest

from agvfmu.core import ReferenceSample, Response, TrackerOutput, Vehicle, body_velocity, wheel_speeds
from agvfmu.core.response import command_for
from agvfmu.mavlink.control import Limits, body_setpoint, limit_command
from agvfmu.mavlink.pipeline import CommandPipeline

VEHICLE = Vehicle(0.1, 0.5)
REFERENCE = ReferenceSample(0.0, 0.0, 0.0, 0.3, 0.2, 0.0, 0.0)


def output_for(v: float, omega: float, saturated: bool = False) -> TrackerOutput:
    left, right = wheel_speeds(v, omega, VEHICLE)
    return TrackerOutput(left, right, v, omega, 0.0, 0.0, 0.0, saturated)


@pytest.mark.parametrize(
    "v, omega, limits, factor",
    [
        (0.5, 0.2, Limits(1.0, 1.0), 1.0),  # within both
        (2.0, 0.5, Limits(1.0, 1.0), 0.5),  # speed
        (0.5, 4.0, Limits(1.0, 1.0), 0.25),  # yaw rate
        (3.0, 6.0, Limits(1.0, 1.5), 0.25),  # both: the tighter one
        (-2.0, 0.0, Limits(0.5, 1.0), 0.25),  # reverse
    ],
)
def test_the_limits_are_one_factor_on_both_and_keep_the_curvature(v, omega, limits, factor):
    lv, lw, scale = limit_command(v, omega, limits)
    assert scale == pytest.approx(factor)
    assert (lv, lw) == pytest.approx((v * factor, omega * factor))
    assert abs(lv) <= limits.speed_max + 1e-12 and abs(lw) <= limits.yaw_rate_max + 1e-12


def test_without_a_vehicle_file_the_setpoint_is_the_applied_wheel_speeds_within_the_limits():
    pipeline = CommandPipeline(VEHICLE)
    pipeline.start(0.0)
    limits = Limits(1.0, 1.0)
    for v, omega in ((0.4, 0.3), (3.0, -0.5), (0.1, -2.5)):
        out = output_for(v, omega)
        command = pipeline.command(0.1, out, REFERENCE, limits)
        expected_v, expected_w, limited = body_setpoint(out, VEHICLE, limits)
        assert (command.law.v, command.law.omega) == (expected_v, expected_w)
        assert command.mapped == (expected_v, expected_w)
        assert (command.setpoint.v, command.setpoint.yaw_rate) == (expected_v, -expected_w)
        assert command.limited == limited


def test_pinned_is_the_laws_own_command_beyond_a_limit_not_the_mapped_one():
    pipeline = CommandPipeline(VEHICLE)
    limits = Limits(1.0, 1.0)
    assert pipeline.limit(output_for(0.2, 0.1, saturated=True), limits).pinned  # the tracker's wheel limit
    assert pipeline.limit(output_for(2.0, 0.1), limits).pinned  # the law asks more speed
    assert pipeline.limit(output_for(0.5, 3.0), limits).pinned  # the law asks more yaw rate
    assert not pipeline.limit(output_for(0.5, 0.5), limits).pinned
    # a car at low speed: the mapping asks the full yaw-rate limit to deliver the law's 0.5 rad/s,
    # the law's own command is within the limits: not pinned (a car through a turn is no fault)
    car = CommandPipeline(VEHICLE, Response(yaw_full_speed=1.0), predict=False)
    command = car.command(0.0, output_for(0.1, 0.5), REFERENCE, limits)
    assert abs(command.mapped[1]) == pytest.approx(1.0) and not command.pinned


def test_with_a_vehicle_file_the_mapped_command_is_bounded_again_as_one_factor():
    """A vehicle that delivers half the speed: the mapping doubles the law's speed past the limit,
    and the limit then scales both channels (the old clamp of v alone changed the curvature)."""
    response = Response(speed_gain=0.5, yaw_gain=0.8)
    pipeline = CommandPipeline(VEHICLE, response, predict=False)
    pipeline.start(0.0)
    limits = Limits(0.6, 2.0)
    command = pipeline.command(0.0, output_for(0.5, 0.4), REFERENCE, limits)
    mapped_v, mapped_w = command_for(response, 0.5, 0.4, 0.5, REFERENCE.v, limits.yaw_rate_max)
    assert mapped_v == pytest.approx(1.0) and mapped_w == pytest.approx(0.5)
    factor = 0.6 / mapped_v
    assert command.mapped == pytest.approx((0.6, mapped_w * factor))
    assert -command.setpoint.yaw_rate / command.setpoint.v == pytest.approx(mapped_w / mapped_v)


def test_with_prediction_the_predictor_is_told_the_command_that_goes_out():
    response = Response(speed_dead_time=0.2, yaw_dead_time=0.2, speed_gain=0.5)
    pipeline = CommandPipeline(VEHICLE, response, predict=True)
    pipeline.start(0.0)
    limits = Limits(0.6, 2.0)
    told = []
    original = pipeline.compensator.sent
    pipeline.compensator.sent = lambda now, v, w: (told.append((v, w)), original(now, v, w))[1]  # type: ignore[method-assign]
    command = pipeline.command(0.04, output_for(0.5, 0.4), REFERENCE, limits)
    assert told == [command.mapped]
    # equal dead times: nothing is held back, so the setpoint is the command the predictor was told
    assert (command.setpoint.v, -command.setpoint.yaw_rate) == pytest.approx(command.mapped)
    assert abs(command.mapped[0]) <= limits.speed_max + 1e-12


def test_a_command_that_is_not_finite_raises_and_nothing_is_made_of_it():
    pipeline = CommandPipeline(VEHICLE)
    bad = TrackerOutput(math.nan, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
    with pytest.raises(ValueError, match="not finite"):
        pipeline.command(0.0, bad, REFERENCE, Limits(1.0, 1.0))


def test_body_velocity_of_the_setpoint_is_the_core_conversion():
    out = output_for(0.3, 0.7)
    v, omega, _ = body_setpoint(out, VEHICLE, Limits(10.0, 10.0))
    assert (v, omega) == pytest.approx(body_velocity(out.omega_left, out.omega_right, VEHICLE))
