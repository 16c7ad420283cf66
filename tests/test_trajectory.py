"""Reference trajectories: closed forms, derivatives, joins, ramps, the route grammar."""

import math

import numpy as np
import pytest

from agvfmu.core import (
    Arc,
    ConstantCurvature,
    Line,
    Route,
    format_route,
    make_reference,
    parse_route,
)

ROUTE = "line 4; arc 1 90; line 1; arc 1 90; line 4; arc 0.8 -90; line 2"


def _derivative(reference, t, eps=1e-6):
    a, b = reference.sample(t - eps), reference.sample(t + eps)
    return [(getattr(b, f) - getattr(a, f)) / (2 * eps) for f in ("x", "y", "theta", "v", "omega")]


def _assert_consistent(reference, t):
    s = reference.sample(t)
    dx, dy, dtheta, dv, domega = _derivative(reference, t)
    assert dx == pytest.approx(s.v * math.cos(s.theta), abs=1e-7)
    assert dy == pytest.approx(s.v * math.sin(s.theta), abs=1e-7)
    assert dtheta == pytest.approx(s.omega, abs=1e-7)
    assert dv == pytest.approx(s.dv, abs=1e-6)
    assert domega == pytest.approx(s.domega, abs=1e-6)


@pytest.mark.parametrize("omega", [0.0, 0.2, -1.5])
def test_constant_curvature_is_a_unicycle_at_constant_speed(omega):
    ref = ConstantCurvature(1.0, -2.0, 0.4, 0.3, omega)
    s0 = ref.sample(0.0)
    assert (s0.x, s0.y, s0.theta) == (1.0, -2.0, 0.4)
    for t in (0.5, 3.0, 17.0, -2.0):
        _assert_consistent(ref, t)
    if omega:
        # a circle of radius v/|omega| around a fixed centre
        centre = (1.0 - 0.3 / omega * math.sin(0.4), -2.0 + 0.3 / omega * math.cos(0.4))
        for t in (1.0, 10.0, 40.0):
            s = ref.sample(t)
            assert math.hypot(s.x - centre[0], s.y - centre[1]) == pytest.approx(0.3 / abs(omega))


def test_route_derivatives_are_consistent_inside_segments_and_ramps():
    route = make_reference(0.0, 0.0, 0.0, 0.5, 0.0, ROUTE, 2.0)
    assert isinstance(route, Route)
    joins = np.cumsum([seg.length for seg in route.segments])
    for t in np.linspace(0.05, route.duration - 0.05, 400):
        s, _, _ = route.progress(t)
        if np.min(np.abs(joins - s)) > 1e-3:
            _assert_consistent(route, t)


def test_route_pose_is_continuous_at_joins_and_ends_at_rest():
    route = Route(parse_route(ROUTE), cruise_speed=0.5, ramp_time=2.0, x0=1.0, y0=2.0, theta0=0.3)
    previous = route.sample(0.0)
    for t in np.arange(0.0, route.duration + 1.0, 0.001):
        s = route.sample(t)
        step = math.hypot(s.x - previous.x, s.y - previous.y)
        assert step <= 0.5 * 0.001 + 1e-12
        assert abs(s.theta - previous.theta) <= 1.25 * 0.5 * 0.001 + 1e-12  # kappa_max * v * dt
        previous = s
    end = route.sample(route.duration + 5.0)
    assert (end.v, end.omega, end.dv, end.domega) == (0.0, 0.0, 0.0, 0.0)
    assert route.sample(route.duration).x == pytest.approx(end.x)
    expected_turn = math.radians(90 + 90 - 90)
    assert end.theta == pytest.approx(0.3 + expected_turn)
    start = route.sample(-3.0)
    assert (start.x, start.y, start.theta, start.v) == (1.0, 2.0, 0.3, 0.0)


def test_route_ramps_reach_cruise_speed_and_cover_the_length():
    route = Route((Line(10.0),), cruise_speed=0.5, ramp_time=2.0)
    assert route.duration == pytest.approx(22.0)
    s, v, dv = route.progress(2.0)
    assert (s, v, dv) == pytest.approx((0.5, 0.5, 0.0), abs=1e-12)
    s, v, _ = route.progress(11.0)
    assert v == 0.5 and s == pytest.approx(5.0)
    assert route.progress(22.0)[0] == pytest.approx(10.0)


def test_route_curvature_sets_omega_on_arcs():
    route = Route((Line(1.0), Arc(2.0, math.pi / 2), Line(1.0)), cruise_speed=0.4, ramp_time=0.0)
    on_arc = route.sample((1.0 + math.pi / 2) / 0.4)
    assert on_arc.omega == pytest.approx(0.4 / 2.0)
    right = Route((Arc(0.5, -math.pi),), cruise_speed=0.25, ramp_time=0.0).sample(1.0)
    assert right.omega == pytest.approx(-0.5)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("", "no segments"),
        ("line", "expected"),
        ("line -1", "length must be > 0"),
        ("arc 1", "expected"),
        ("arc 0 90", "radius must be > 0"),
        ("arc 1 0", "angle must not be 0"),
        ("spiral 3", "expected"),
        ("line four", "numbers expected"),
        ("line nan", "finite"),
    ],
)
def test_bad_route_strings_are_refused_with_a_reason(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_route(spec)


def test_route_string_round_trip_and_short_route_refused():
    segments = parse_route(ROUTE)
    assert parse_route(format_route(segments)) == segments
    with pytest.raises(ValueError, match="shorter than its two ramps"):
        Route((Line(0.5),), cruise_speed=0.5, ramp_time=2.0)
