"""Differential-drive kinematics: wheel speeds, saturation, the exact arc."""

import math

import numpy as np
import pytest

from agvfmu.core import (
    Vehicle,
    arc_displacement,
    body_velocity,
    saturate_wheel_speeds,
    sinc,
    wheel_speeds,
)

VEHICLE = Vehicle(wheel_radius=0.1, track_width=0.5)


def test_wheel_speeds_match_the_design_formulas_and_invert():
    left, right = wheel_speeds(0.4, 0.8, VEHICLE)
    assert right == pytest.approx((0.4 + 0.8 * 0.25) / 0.1)
    assert left == pytest.approx((0.4 - 0.8 * 0.25) / 0.1)
    v, omega = body_velocity(left, right, VEHICLE)
    assert (v, omega) == pytest.approx((0.4, 0.8))


def test_saturation_scales_both_wheels_by_one_factor():
    left, right, hit = saturate_wheel_speeds(-30.0, 12.0, 10.0)
    assert hit and left == pytest.approx(-10.0) and right == pytest.approx(4.0)
    assert saturate_wheel_speeds(-3.0, 2.0, 10.0) == (-3.0, 2.0, False)
    assert saturate_wheel_speeds(-300.0, 2.0, 0.0) == (-300.0, 2.0, False)
    # curvature omega / v is kept
    v0, w0 = body_velocity(-30.0, 12.0, VEHICLE)
    v1, w1 = body_velocity(left, right, VEHICLE)
    assert w1 / v1 == pytest.approx(w0 / v0)


def test_saturation_on_arrays_matches_scalars():
    rng = np.random.default_rng(3)
    left, right = rng.uniform(-40, 40, 500), rng.uniform(-40, 40, 500)
    bl, br, bs = saturate_wheel_speeds(left, right, 25.0)
    for i in range(500):
        sl, sr, ss = saturate_wheel_speeds(float(left[i]), float(right[i]), 25.0)
        assert (sl, sr, ss) == pytest.approx((bl[i], br[i], bool(bs[i])), rel=1e-15)


def test_sinc_series_joins_the_direct_formula():
    for x in (1e-4 * (1 - 1e-12), 1e-4 * (1 + 1e-12), 3e-5, -7e-5, 0.0):
        assert sinc(x) == pytest.approx(math.sin(x) / x if x else 1.0, rel=1e-15)
    xs = np.array([0.0, 1e-6, 5e-5, 1e-3, 1.0, -2.0])
    np.testing.assert_allclose(sinc(xs), [sinc(float(x)) for x in xs], rtol=1e-15)


@pytest.mark.parametrize("omega", [0.0, 1e-9, 0.3, -2.0, 12.0])
def test_arc_displacement_is_the_exact_unicycle_motion(omega):
    theta, v, h = 0.7, 0.4, 0.9
    dx, dy = arc_displacement(theta, v * h, omega * h)
    if abs(omega) > 1e-6:
        ex = v / omega * (math.sin(theta + omega * h) - math.sin(theta))
        ey = -v / omega * (math.cos(theta + omega * h) - math.cos(theta))
    else:  # the straight line, to first order in omega
        ex, ey = v * h * math.cos(theta + omega * h / 2), v * h * math.sin(theta + omega * h / 2)
    assert (dx, dy) == pytest.approx((ex, ey), rel=1e-12, abs=1e-15)
    # and it agrees with a fine integration of the unicycle
    n = 20000
    t = (np.arange(n) + 0.5) * h / n
    ix = np.sum(v * np.cos(theta + omega * t)) * h / n
    iy = np.sum(v * np.sin(theta + omega * t)) * h / n
    assert (dx, dy) == pytest.approx((ix, iy), abs=1e-8)
