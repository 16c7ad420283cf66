"""The pure law: the Lyapunov identity, scalar/batch agreement, validation, headings."""

import math

import numpy as np
import pytest

from agvfmu.core import (
    Gains,
    ReferenceSample,
    Vehicle,
    backstepping_command,
    lyapunov,
    lyapunov_rate,
    track,
    tracking_error,
    wrap_angle,
)

RNG_SEED = 20261213


def _reference_inputs(t):
    """A reference whose v_r and omega_r vary in time (dv_r, domega_r != 0)."""
    v = 0.3 + 0.1 * math.sin(1.3 * t)
    omega = 0.2 + 0.15 * math.cos(0.7 * t)
    dv = 0.13 * math.cos(1.3 * t)
    domega = -0.105 * math.sin(0.7 * t)
    return v, omega, dv, domega


def _closed_loop_rhs(state, gains):
    """World-frame closed loop: robot and reference unicycles, the law in between."""
    x, y, th, xr, yr, thr, t = state
    v_r, w_r, dv_r, dw_r = _reference_inputs(t)
    err = tracking_error(x, y, th, xr, yr, thr)
    v, w = backstepping_command(err, ReferenceSample(xr, yr, thr, v_r, w_r, dv_r, dw_r), gains)
    return np.array(
        [v * math.cos(th), v * math.sin(th), w, v_r * math.cos(thr), v_r * math.sin(thr), w_r, 1.0]
    )


def _rk4(state, gains, h, substeps=4):
    dt = h / substeps
    for _ in range(substeps):
        k1 = _closed_loop_rhs(state, gains)
        k2 = _closed_loop_rhs(state + 0.5 * dt * k1, gains)
        k3 = _closed_loop_rhs(state + 0.5 * dt * k2, gains)
        k4 = _closed_loop_rhs(state + dt * k3, gains)
        state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


def _lyapunov_of(state, gains):
    x, y, th, xr, yr, thr, t = state
    v_r, w_r, dv_r, dw_r = _reference_inputs(t)
    err = tracking_error(x, y, th, xr, yr, thr)
    _, w = backstepping_command(err, ReferenceSample(xr, yr, thr, v_r, w_r, dv_r, dw_r), gains)
    return lyapunov(err, w, gains), lyapunov_rate(err, w, gains)


def _random_states(count):
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(count):
        gains = Gains(*rng.uniform([0.5, 0.5, 1.0, 0.5], [4.0, 4.0, 30.0, 6.0]))
        xr, yr, thr = rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-10, 10)
        # robot placed at a random error (x_e, y_e, theta_e) from the reference
        x_e, y_e, th_e = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-2.8, 2.8)
        th = thr - th_e
        x = xr - (math.cos(th) * x_e - math.sin(th) * y_e)
        y = yr - (math.sin(th) * x_e + math.cos(th) * y_e)
        yield gains, np.array([x, y, th, xr, yr, thr, rng.uniform(0, 50)])


@pytest.mark.parametrize("case", range(4))
def test_lyapunov_identity_holds_along_the_closed_loop(case):
    """dV/dt by central finite difference along the integrated loop equals the closed form.

    Fourth-order central difference of V over the RK4-integrated world-frame loop (robot and
    reference unicycles), reference with time-varying v_r and omega_r.
    """
    delta = 1e-4
    worst = 0.0
    for index, (gains, state) in enumerate(_random_states(100)):
        if index % 4 != case:
            continue
        v = {m: _lyapunov_of(_rk4(state, gains, m * delta, 8), gains)[0] for m in (-2, -1, 1, 2)}
        _, rate = _lyapunov_of(state, gains)
        finite_difference = (v[-2] - 8 * v[-1] + 8 * v[1] - v[2]) / (12 * delta)
        mismatch = abs(finite_difference - rate) / abs(rate)
        worst = max(worst, mismatch)
        assert rate < 0.0
    assert worst < 1e-8  # measured: 3e-10 at worst over these 100 states


def test_lyapunov_identity_detects_a_wrong_law():
    """The same check fails by orders of magnitude when a term of the law is dropped."""
    gains, state = next(_random_states(1))
    delta = 1e-4

    def broken_v(state):
        x, y, th, xr, yr, thr, t = state
        v_r, w_r, dv_r, dw_r = _reference_inputs(t)
        err = tracking_error(x, y, th, xr, yr, thr)
        # domega_r and dv_r withheld: what a tracker fed zeros for them computes
        v, w = backstepping_command(err, ReferenceSample(xr, yr, thr, v_r, w_r, 0.0, 0.0), gains)
        return err, v, w

    def rhs(state):
        x, y, th, xr, yr, thr, t = state
        v_r, w_r, _, _ = _reference_inputs(t)
        _, v, w = broken_v(state)
        return np.array(
            [v * math.cos(th), v * math.sin(th), w, v_r * math.cos(thr), v_r * math.sin(thr), w_r, 1.0]
        )

    def step(state, h):
        k1 = rhs(state)
        k2 = rhs(state + 0.5 * h * k1)
        k3 = rhs(state + 0.5 * h * k2)
        k4 = rhs(state + h * k3)
        return state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def value(state):
        err, _, w = broken_v(state)
        return lyapunov(err, w, gains), lyapunov_rate(err, w, gains)

    fd = (value(step(state, delta))[0] - value(step(state, -delta))[0]) / (2 * delta)
    assert abs(fd - value(state)[1]) / abs(value(state)[1]) > 1e-4


def _random_inputs(n, seed=1):
    rng = np.random.default_rng(seed)
    return dict(
        x=rng.uniform(-5, 5, n),
        y=rng.uniform(-5, 5, n),
        theta=rng.uniform(-20, 20, n),
        x_r=rng.uniform(-5, 5, n),
        y_r=rng.uniform(-5, 5, n),
        theta_r=rng.uniform(-20, 20, n),
        v=rng.uniform(-1, 1, n),
        omega=rng.uniform(-1, 1, n),
        dv=rng.uniform(-1, 1, n),
        domega=rng.uniform(-1, 1, n),
    )


def test_scalar_and_batch_evaluation_agree():
    gains = Gains(1.4, 1.4, 25.0, 5.0)
    vehicle = Vehicle(0.1, 0.5, wheel_speed_max=20.0)
    d = _random_inputs(2000)
    ref = ReferenceSample(d["x_r"], d["y_r"], d["theta_r"], d["v"], d["omega"], d["dv"], d["domega"])
    batch = track(ref, d["x"], d["y"], d["theta"], gains, vehicle)
    assert batch.saturated.any() and not batch.saturated.all()
    for i in range(2000):
        ref_i = ReferenceSample(*(float(getattr(ref, f)[i]) for f in ReferenceSample._fields))
        one = track(ref_i, float(d["x"][i]), float(d["y"][i]), float(d["theta"][i]), gains, vehicle)
        for field in one._fields:
            if field == "saturated":
                assert one.saturated == bool(batch.saturated[i])
            else:
                assert isinstance(getattr(one, field), float)
                np.testing.assert_allclose(
                    getattr(one, field), getattr(batch, field)[i], rtol=1e-12, atol=1e-12
                )


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(k1=0.0, k2=1, k3=1, k4=1), "k1"),
        (dict(k1=1, k2=-2.0, k3=1, k4=1), "k2"),
        (dict(k1=1, k2=1, k3=float("nan"), k4=1), "k3"),
        (dict(k1=1, k2=1, k3=1, k4=float("inf")), "k4"),
        (dict(k1="a", k2=1, k3=1, k4=1), "k1"),
    ],
)
def test_bad_gains_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"Gains\.{field}\b"):
        Gains(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(wheel_radius=0.0), "wheel_radius"),
        (dict(wheel_radius=-0.1), "wheel_radius"),
        (dict(track_width=0.0), "track_width"),
        (dict(track_width=float("nan")), "track_width"),
        (dict(wheel_speed_max=-1.0), "wheel_speed_max"),
        (dict(wheel_speed_max=float("inf")), "wheel_speed_max"),
    ],
)
def test_bad_vehicle_raises_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"Vehicle\.{field}\b"):
        Vehicle(**kwargs)


def test_wrap_angle_range_and_batch_identity():
    values = np.concatenate([np.linspace(-50, 50, 10001), [math.pi, -math.pi, 3 * math.pi, 0.0]])
    wrapped = wrap_angle(values)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi
    assert wrap_angle(-1e-300) == -1e-300
    np.testing.assert_array_equal(wrapped, [wrap_angle(float(v)) for v in values])
    np.testing.assert_allclose(np.cos(wrapped), np.cos(values), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(values), atol=1e-12)


@pytest.mark.parametrize("n", [-7, -1, 1, 3, 50])
def test_measured_heading_plus_full_turns_gives_the_same_command(n):
    gains = Gains(3, 3, 10, 4)
    vehicle = Vehicle(0.1, 0.5)
    d = _random_inputs(200, seed=n + 100)
    ref = ReferenceSample(d["x_r"], d["y_r"], d["theta_r"], d["v"], d["omega"], d["dv"], d["domega"])
    base = track(ref, d["x"], d["y"], d["theta"], gains, vehicle)
    turned = track(ref, d["x"], d["y"], d["theta"] + 2 * math.pi * n, gains, vehicle)
    ref_turned = ref._replace(theta=ref.theta - 2 * math.pi * n)
    both = track(ref_turned, d["x"], d["y"], d["theta"] + 2 * math.pi * n, gains, vehicle)
    for other in (turned, both):
        for field in ("omega_left", "omega_right", "v_cmd", "omega_cmd", "x_e", "y_e", "theta_e"):
            np.testing.assert_allclose(getattr(other, field), getattr(base, field), atol=1e-9)


def test_headings_either_side_of_pi_take_the_short_way():
    gains = Gains(1.4, 1.4, 25.0, 5.0)
    vehicle = Vehicle(0.1, 0.5)
    ref = ReferenceSample(0.0, 0.0, math.radians(179.0), 0.0, 0.0, 0.0, 0.0)
    out = track(ref, 0.0, 0.0, math.radians(-179.0), gains, vehicle)
    assert out.theta_e == pytest.approx(math.radians(-2.0), abs=1e-12)
    assert out.omega_cmd < 0.0  # clockwise: from -179 deg down through -180 to 179 deg
    out = track(ref._replace(theta=math.radians(-179.0)), 0.0, 0.0, math.radians(179.0), gains, vehicle)
    assert out.theta_e == pytest.approx(math.radians(2.0), abs=1e-12)
    assert out.omega_cmd > 0.0


def test_heading_error_of_exactly_pi_is_defined_as_plus_pi():
    """At theta_e = +-pi, sin(theta_e/2) jumps; both signs are treated as +pi (turn left)."""
    gains = Gains(1.4, 1.4, 25.0, 5.0)
    vehicle = Vehicle(0.1, 0.5)
    ref = ReferenceSample(0.0, 0.0, math.pi, 0.0, 0.0, 0.0, 0.0)
    from_left = track(ref, 0.0, 0.0, 0.0, gains, vehicle)
    from_right = track(ref._replace(theta=-math.pi), 0.0, 0.0, 0.0, gains, vehicle)
    assert from_left == from_right
    assert from_left.theta_e == math.pi
    assert from_left.omega_cmd == pytest.approx(gains.k4)


def test_wheel_speed_limit_scales_both_wheels_and_keeps_curvature():
    gains = Gains(1.4, 1.4, 25.0, 5.0)
    ref = ReferenceSample(1.0, 0.0, math.pi / 2, 0.2, 0.2, 0.0, 0.0)
    free = track(ref, 0.5, 0.3, 2 * math.pi / 3, gains, Vehicle(0.1, 0.5))
    limited = track(ref, 0.5, 0.3, 2 * math.pi / 3, gains, Vehicle(0.1, 0.5, wheel_speed_max=10.0))
    assert not free.saturated and limited.saturated
    assert max(abs(limited.omega_left), abs(limited.omega_right)) == pytest.approx(10.0)
    assert limited.omega_left / limited.omega_right == pytest.approx(free.omega_left / free.omega_right)
    assert (limited.v_cmd, limited.omega_cmd) == (free.v_cmd, free.omega_cmd)
