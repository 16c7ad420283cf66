"""The channel response model and the dead-time predictor (agvfmu.core.response)."""

from __future__ import annotations

import copy
import dataclasses
import math
import random
from types import SimpleNamespace

import numpy as np
import pytest

from agvfmu.core import DiffDrivePlant, PlantOptions, Vehicle, wheel_speeds, wrap_angle
from agvfmu.core.response import DelayPredictor, Response, RoverModel, compose_pose, relative_pose

FIELD = Response(
    speed_dead_time=0.25, yaw_dead_time=0.1, speed_lag=0.1, yaw_lag=0.07, accel_max=1.0, pose_delay=0.05
)


def _commands(n: int, seed: int) -> list[tuple[float, float]]:
    rng = random.Random(seed)
    return [(rng.uniform(-0.5, 1.0), rng.uniform(-1.0, 1.0)) for _ in range(n)]


@pytest.mark.parametrize(
    "options", [PlantOptions(), PlantOptions(dead_time=0.25), PlantOptions(dead_time=0.2, wheel_lag=0.1)]
)
def test_wheel_plant_is_the_special_case_of_equal_channels(options: PlantOptions) -> None:
    vehicle = Vehicle()
    plant = DiffDrivePlant(0.1, -0.2, 0.3, vehicle, options)
    model = RoverModel(0.1, -0.2, 0.3, Response.from_plant(options, vehicle.wheel_radius))
    h = 0.01
    for k, (v, omega) in enumerate(_commands(300, 1)):
        plant.step(k * h, h, *wheel_speeds(v, omega, vehicle))
        model.step(k * h, h, v, omega)
    assert model.pose == pytest.approx((plant.x, plant.y, plant.theta), abs=1e-12)


def test_each_channel_has_its_own_dead_time() -> None:
    model = RoverModel(0.0, 0.0, 0.0, Response(speed_dead_time=0.3, yaw_dead_time=0.1))
    model.command(0.0, 1.0, 0.5)
    model.advance(0.1 - 1e-9)
    assert model.velocity == (0.0, 0.0)
    model.advance(0.2)
    assert model.velocity == (0.0, 0.5)
    model.advance(0.3 + 1e-9)
    assert model.velocity == (1.0, 0.5)
    # it turned in place from 0.1 to 0.3 s, then drove an arc
    assert model.theta == pytest.approx(0.5 * (0.3 + 1e-9 - 0.1))


def test_acceleration_limit_and_gains() -> None:
    model = RoverModel(0.0, 0.0, 0.0, Response(accel_max=0.5, speed_gain=0.9, yaw_gain=0.5))
    model.command(0.0, 1.0, 1.0)
    model.advance(1.0)
    assert model.velocity == pytest.approx((0.5, 0.5))
    model.advance(3.0)
    assert model.velocity == pytest.approx((0.9, 0.5))


def test_car_like_delivery() -> None:
    car = Response(yaw_full_speed=1.0, turn_radius_min=1.5)
    standing = RoverModel(0.0, 0.0, 0.0, car)
    standing.step(0.0, 1.0, 0.0, 1.0)
    assert standing.pose == (0.0, 0.0, 0.0)  # cannot turn in place
    slow = RoverModel(0.0, 0.0, 0.0, car)
    slow.step(0.0, 1.0, 0.5, 0.2)
    assert slow.velocity[1] == pytest.approx(0.1)  # half the yaw rate at half the full speed
    tight = RoverModel(0.0, 0.0, 0.0, car)
    tight.step(0.0, 1.0, 1.2, 2.0)
    assert tight.velocity[1] == pytest.approx(1.2 / 1.5)  # the turning radius bounds it


def test_compose_and_relative_are_inverse() -> None:
    a, b = (1.0, -2.0, 2.5), (-0.3, 0.7, -1.2)
    assert compose_pose(a, relative_pose(a, b)) == pytest.approx(b)


@pytest.mark.slow
def test_predictor_is_exact_on_its_own_model() -> None:
    vehicle = RoverModel(0.0, 0.0, 0.0, FIELD, record=5.0)
    predictor = DelayPredictor(FIELD)
    assert predictor.lead == 0.1 and predictor.horizon == pytest.approx(0.15)
    h, worst, moved = 0.04, 0.0, 0.0
    for k, (v, omega) in enumerate(_commands(200, 2)):
        t = k * h
        vehicle.command(t, v, omega)
        predictor.command(t, v, omega)
        vehicle.advance(t)
        if k > 10:
            measured_at = t - FIELD.pose_delay
            measured = vehicle.pose_at(measured_at)
            future = copy.deepcopy(vehicle)
            future.advance(t + predictor.lead)
            predicted = predictor.predict(measured, measured_at, t)
            worst = max(worst, *(abs(p - q) for p, q in zip(predicted, future.pose, strict=True)))
            moved = max(moved, math.dist(measured[:2], future.pose[:2]))
    assert worst < 1e-9
    assert moved > 0.05  # the prediction had something to do


def test_predictor_without_delay_returns_the_measurement() -> None:
    predictor = DelayPredictor(Response())
    predictor.command(0.0, 1.0, 0.5)
    assert predictor.predict((1.0, 2.0, 0.3), 0.5, 0.5) == pytest.approx((1.0, 2.0, 0.3))


@pytest.mark.parametrize("field", ["speed_dead_time", "accel_max", "turn_radius_min", "pose_delay"])
def test_response_rejects_negative_and_non_finite(field: str) -> None:
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match=field):
            Response(**{field: bad})
    with pytest.raises(ValueError, match="speed_gain"):
        Response(speed_gain=0.0)


def test_command_for_inverts_the_delivery_in_steady_state() -> None:
    from agvfmu.core.response import command_for

    car = Response(speed_gain=0.9, yaw_gain=0.8, yaw_full_speed=1.0)
    for v, omega in ((0.5, 0.3), (1.2, -0.4), (-0.6, 0.2)):
        v_ask, omega_ask = command_for(car, v, omega, speed_now=v, v_ref=v)
        model = RoverModel(0.0, 0.0, 0.0, car)
        model.step(0.0, 1.0, v_ask, omega_ask)
        assert model.velocity == pytest.approx((v, omega))
    # bounded: never more than the yaw-rate limit, never amplified without end at rest
    assert command_for(car, 0.0, 0.5, 0.0, 0.5, yaw_rate_max=1.0)[1] == 1.0
    assert command_for(car, 0.0, 0.1, 0.0, 0.5)[1] == pytest.approx(0.1 / (0.8 * 0.1))


def test_command_for_keeps_the_speed_a_tight_turn_needs() -> None:
    from agvfmu.core.response import command_for

    car = Response(turn_radius_min=0.5)
    assert command_for(car, 0.1, 1.0, 0.1, v_ref=0.5) == (0.5, 1.0)  # 1 rad/s needs 0.5 m/s
    assert command_for(car, 0.1, 4.0, 0.1, v_ref=0.5) == (0.5, 4.0)  # never above the reference's
    assert command_for(car, -0.1, 1.0, 0.1, v_ref=0.5) == (-0.5, 1.0)  # reversing stays reversing
    assert command_for(car, 0.0, 1.0, 0.0, v_ref=-0.5) == (-0.5, 1.0)
    assert command_for(car, 0.8, 1.0, 0.8, v_ref=0.5) == (0.8, 1.0)  # feasible: unchanged
    assert command_for(Response(), 0.0, 1.0, 0.0, v_ref=0.5) == (0.0, 1.0)  # turns in place


def test_tightest_turn_of_references() -> None:
    from agvfmu.core import make_reference
    from agvfmu.core.trajectory import tightest_turn

    assert tightest_turn(make_reference(0, 0, 0, v_ref0=0.5, omega_ref0=0.25)) == 2.0
    assert tightest_turn(make_reference(0, 0, 0, v_ref0=0.5, omega_ref0=0.0)) == math.inf
    assert tightest_turn(make_reference(0, 0, 0, v_ref0=0.0, omega_ref0=0.3)) == 0.0
    route = make_reference(
        0, 0, 0, v_ref0=0.5, omega_ref0=0.0, route="line 2; arc 1.5 90; line 1; arc 0.8 -45"
    )
    assert tightest_turn(route) == 0.8


def test_aligned_channels_make_the_prediction_exact_to_the_slower_dead_time() -> None:
    from agvfmu.core.response import ChannelAlignment

    alignment = ChannelAlignment(FIELD)
    assert alignment.holds == pytest.approx((0.0, 0.15))
    vehicle = RoverModel(0.0, 0.0, 0.0, FIELD, record=60.0)
    predictor = DelayPredictor(alignment.response)
    assert predictor.lead == 0.25
    h, sent, predictions = 0.05, [], []
    for k, (v, omega) in enumerate(_commands(200, 4)):
        t = k * h
        v_out, omega_out = alignment.send(t, v, omega)
        sent.append((t, v, omega, v_out, omega_out))
        vehicle.command(t, v_out, omega_out)
        predictor.command(t, v, omega)  # the law's command: the model has both dead times slow
        vehicle.advance(t)
        if k > 10:
            measured_at = t - FIELD.pose_delay
            predictions.append((t, predictor.predict(vehicle.pose_at(measured_at), measured_at, t)))
    vehicle.advance(200 * h)
    worst = max(
        abs(p - q)
        for t, predicted in predictions
        if t + predictor.lead < 199 * h
        for p, q in zip(predicted, vehicle.pose_at(t + predictor.lead), strict=True)
    )
    assert worst < 1e-9
    # the yaw rate sent is the law's of 0.15 s before (3 slots of 0.05 s), the speed is today's
    for (_, v, _, v_out, omega_out), earlier in zip(sent[3:], sent, strict=False):
        assert v_out == v and omega_out == earlier[2]
    assert sent[0][4] == 0.0  # nothing old enough yet: the initial yaw rate


def test_on_grid_rounds_the_delays_to_whole_steps() -> None:
    measured = Response(speed_dead_time=0.2472, yaw_dead_time=0.0923, pose_delay=0.0004, speed_lag=0.1)
    gridded = measured.on_grid(0.01)
    assert (gridded.speed_dead_time, gridded.yaw_dead_time, gridded.pose_delay) == pytest.approx(
        (0.25, 0.09, 0.0)
    )
    assert gridded.speed_lag == 0.1
    for value in (gridded.speed_dead_time, gridded.yaw_dead_time, gridded.prediction_horizon):
        assert abs(value / 0.01 - round(value / 0.01)) < 1e-9
    with pytest.raises(ValueError, match="step"):
        measured.on_grid(0.0)


def test_command_equations_on_arrays_are_command_for_run_by_run() -> None:
    # kills: a run's low-speed fall-off, yaw-rate bound or kept speed applied to the runs whose
    # response has none (a "none" that is not run by run)
    import numpy as np

    from agvfmu.core.response import command_equations, command_for

    responses = [
        Response(),
        Response(speed_gain=0.9, yaw_gain=0.8),
        Response(yaw_full_speed=1.0),
        Response(turn_radius_min=0.5),
        Response(speed_gain=0.9, yaw_gain=0.5, yaw_full_speed=1.0, turn_radius_min=0.5),
    ]
    rng = random.Random(5)
    cases = [
        (r, rng.uniform(-0.3, 0.8), rng.uniform(-2.0, 2.0), rng.uniform(-0.2, 1.2), rng.choice([0.5, -0.3, 0.0]),
         rng.choice([0.0, 1.0]))
        for _ in range(40) for r in responses
    ]  # fmt: skip
    columns = list(zip(*cases, strict=True))
    arrays = SimpleNamespace(
        **{f.name: np.array([getattr(r, f.name) for r in columns[0]]) for f in dataclasses.fields(Response)}
    )
    v, omega, speed, v_ref, yaw_max = (np.array(c) for c in columns[1:])
    v_ask, omega_ask = command_equations(
        arrays, v, omega, speed, v_ref, yaw_max, 0.1,
        np.abs, np.minimum, np.maximum, np.copysign, np.where, np.any,  # type: ignore[arg-type]
    )  # fmt: skip
    expected = np.array([command_for(r, a, b, c, d, e) for r, a, b, c, d, e in cases])
    assert np.array_equal(np.stack([v_ask, omega_ask], 1), expected)
    assert np.sum(np.abs(expected[:, 1] - omega) > 1e-3) > 100  # the yaw rate mapped in most cases
    assert np.sum(np.abs(expected[:, 0] - v) > 1e-3) > 40  # the speed too (gains, kept for a turn)


def test_command_for_feeds_each_lag_forward() -> None:
    """A lagged channel asked v + lag * dv follows a ramp of v without falling behind."""
    from agvfmu.core.response import command_for

    laggy = Response(speed_lag=0.3, yaw_lag=0.2)
    assert command_for(laggy, 0.5, 0.2, 0.5, 0.5, dv_ref=0.4, domega_ref=-0.5) == pytest.approx((0.62, 0.1))
    model, plain = RoverModel(0.0, 0.0, 0.0, laggy), RoverModel(0.0, 0.0, 0.0, laggy)
    h, ramp = 0.01, 0.4  # m/s^2
    for k in range(300):
        t = k * h
        model.step(t, h, *command_for(laggy, ramp * t, 0.0, 0.0, ramp * t, dv_ref=ramp))
        plain.step(t, h, ramp * t, 0.0)
    # after the lag's transient the fed-forward channel is on the ramp; the plain one 0.3 s behind
    assert model.velocity[0] == pytest.approx(ramp * 3.0, abs=5e-3)  # h/2 of zero-order hold
    assert plain.velocity[0] == pytest.approx(ramp * (3.0 - 0.3), abs=5e-3)


# -- what ArduPilot Rover SITL showed (agvfmu.tools.bench.sitl): yaw ramps, speed trim, caps ------

SITL_SKID = Response(
    speed_dead_time=0.16, speed_lag=0.16, accel_max=1.0, speed_trim_time=4.9, yaw_accel_max=2.1,
    yaw_rate_max=2.094, speed_max=3.0, internal_step=0.01,
)  # fmt: skip
SITL_CAR = dataclasses.replace(
    SITL_SKID, speed_lag=0.47, speed_trim_time=0.93, yaw_full_speed=1.0, turn_radius_min=0.9, speed_max=5.0
)


def _speeds(response: Response, asked: float, until: float, h: float = 0.01) -> list[float]:
    model = RoverModel(0.0, 0.0, 0.0, response)
    model.command(0.0, asked, 0.0)
    out = []
    for k in range(1, round(until / h) + 1):
        model.advance(k * h)
        out.append(model.velocity[0])
    return out


def test_the_limit_acts_on_the_setpoint_and_the_channel_lags_behind_its_ramp() -> None:
    """ArduPilot's structure (ATC_ACCEL_MAX limits the speed asked of its controller): after a step
    the setpoint ramps at the limit and the speed follows that ramp through the lag, closed form
    v = a (t - lag (1 - exp(-t / lag))) until the ramp ends, then the lag's decay. Kills: the limit
    on the channel's own rate (which ramps at once), either stage missing, the setpoint not kept."""
    lag, accel, asked = 0.2, 1.0, 0.5
    model = RoverModel(0.0, 0.0, 0.0, Response(speed_lag=lag, accel_max=accel))
    model.command(0.0, asked, 0.0)
    for t in (0.05, 0.3, 0.5):
        model.advance(t)
        assert model.velocity[0] == pytest.approx(accel * (t - lag * (1.0 - math.exp(-t / lag))), abs=1e-6)
    at_end = accel * (0.5 - lag * (1.0 - math.exp(-0.5 / lag)))
    for t in (0.7, 1.5):
        model.advance(t)
        assert model.velocity[0] == pytest.approx(
            asked - (asked - at_end) * math.exp(-(t - 0.5) / lag), abs=1e-6
        )
    # a setpoint below the limit is only lagged: a ramp asked at 0.3 m/s^2 is followed lag * 0.3 behind
    model = RoverModel(0.0, 0.0, 0.0, Response(speed_lag=lag, accel_max=accel))
    for k in range(301):
        model.command(k * 0.01, 0.3 * k * 0.01, 0.0)
    model.advance(3.0)
    assert model.velocity[0] == pytest.approx(0.3 * 3.0 - 0.3 * lag, abs=2e-3)


def test_the_speed_trim_overshoots_after_a_ramp_and_settles_at_the_steady_gain() -> None:
    # kills: the trim integrating the wrong sign, not at all, or towards the asked speed instead of
    # speed_gain times it; the queue still holding speed_gain * v (the gain applied twice)
    trimmed = dataclasses.replace(SITL_CAR, speed_gain=0.95)
    plain = dataclasses.replace(trimmed, speed_trim_time=0.0)
    with_trim, without = _speeds(trimmed, 0.5, 12.0), _speeds(plain, 0.5, 12.0)
    assert max(without) == pytest.approx(0.95 * 0.5, abs=1e-9)  # a lag and a ramp never overshoot
    assert max(with_trim) > 1.1 * 0.95 * 0.5  # the ramp's lag wound the trim up (SITL car: +30 %)
    assert with_trim[-1] == pytest.approx(0.95 * 0.5, abs=1e-3)  # and it settles where the plain one does


def test_a_yaw_rate_step_ramps_at_the_acceleration_limit_to_the_cap() -> None:
    model = RoverModel(0.0, 0.0, 0.0, SITL_SKID)
    model.command(0.0, 0.0, 3.0)  # past ATC_STR_RAT_MAX
    model.advance(0.5)
    assert model.velocity[1] == pytest.approx(2.1 * 0.5)
    model.advance(2.0)
    assert model.velocity[1] == pytest.approx(2.094)  # the vehicle's cap, not the 3 rad/s asked


def test_limit_command_keeps_the_curvature_and_says_when_it_limited() -> None:
    from agvfmu.core.kinematics import select_scalar
    from agvfmu.core.response import limit_command

    ops = (abs, min, select_scalar)
    assert limit_command(0.5, 1.0, 3.0, 2.0, *ops) == (0.5, 1.0, False)
    v, omega, limited = limit_command(0.5, 4.0, 3.0, 2.0, *ops)
    assert limited and omega == pytest.approx(2.0) and v / omega == pytest.approx(0.5 / 4.0)
    v, omega, limited = limit_command(-6.0, 1.0, 3.0, 2.0, *ops)
    assert limited and v == pytest.approx(-3.0) and omega == pytest.approx(0.5)
    assert limit_command(9.0, 9.0, 0.0, 0.0, *ops) == (9.0, 9.0, False)  # no caps


@pytest.mark.parametrize("predict", [False, True])
def test_the_batch_runs_the_sitl_responses_as_the_per_run_loop(predict: bool) -> None:
    # kills: BatchRover without the trim or the caps, the batch not scaling the law's command to
    # the caps as the per-run loop (and the gateway) does, the mapping not bounded by yaw_rate_max
    from agvfmu.sim.batch import BatchRuns, simulate_batch
    from agvfmu.sim.scenarios import load_scenario
    from agvfmu.sim.simulation import simulate

    gains = {"k1": 1.0, "k2": 2.0, "k3": 8.0, "k4": 4.0, "wheel_speed_max": 30.0}
    tight = dataclasses.replace(SITL_SKID, yaw_rate_max=0.8)  # the circle's start needs more: pinned
    scenarios = [
        dataclasses.replace(load_scenario(name).replace(tracker=gains), response=r, predict=predict, stop_time=10.0)
        for name, r in (
            ("warehouse-route", SITL_SKID), ("paper-circle", tight),
            ("warehouse-route", dataclasses.replace(SITL_CAR, turn_radius_min=0.5)),
        )
    ]  # fmt: skip
    batch = simulate_batch(BatchRuns.from_scenarios(scenarios), 0.01, 10.0, keep_trajectories=True)
    assert batch.trajectories is not None
    for i, scenario in enumerate(scenarios):
        alone = simulate(scenario)
        assert np.max(np.abs(batch.trajectories[i] - alone.data)) < 1e-9, scenario.name
    assert batch.pinned_time[1] > 0.5  # held at 0.8 rad/s while it turns onto the circle
    omega = batch.trajectories[1][:, 18]
    assert np.max(np.abs(omega)) <= 0.8 + 1e-9  # the vehicle never turned faster than its cap


# -- the reported speed's bias against the pose's (issue 17: Rover's speed loop closes on its EKF) --


def _drive(bias: float, seconds: float, omega: float = 0.0, dt: float = 0.02, start: float = 0.0):
    from agvfmu.core.response import SpeedBias

    estimate, x, y, theta, v = SpeedBias(), 0.0, 0.0, 0.3, 0.5
    for k in range(round(seconds / dt) + 1):
        t = start + k * dt
        estimate.update(t, x, y, theta, v - bias)  # the pose moves at v; the vehicle reports v - bias
        x, y = (
            x + v * dt * math.cos(theta + 0.5 * omega * dt),
            y + v * dt * math.sin(theta + 0.5 * omega * dt),
        )
        theta = wrap_angle(theta + omega * dt)
    return estimate


@pytest.mark.parametrize("omega", [0.0, 0.6, -1.0])
@pytest.mark.parametrize("bias", [0.025, -0.01, 0.0])
def test_the_speed_bias_is_the_poses_speed_less_the_reported_on_lines_and_arcs(bias, omega):
    assert _drive(bias, 3.0, omega).bias == pytest.approx(bias, abs=2e-4)


def test_the_speed_bias_waits_for_its_window_forgets_and_is_bounded():
    from agvfmu.core.response import SPEED_BIAS_LIMIT, SPEED_BIAS_WINDOW, SpeedBias

    assert _drive(0.03, 0.9 * SPEED_BIAS_WINDOW).bias == 0.0  # not enough time in its sums yet
    assert _drive(0.5, 3.0).bias == SPEED_BIAS_LIMIT and _drive(-0.5, 3.0).bias == -SPEED_BIAS_LIMIT
    learnt = SpeedBias()
    for k in range(401):  # 3 s reported 3 cm/s slow, then the truth: the old bias is forgotten
        t = 0.02 * k
        learnt.update(t, 0.5 * t, 0.0, 0.0, 0.47 if t <= 3.0 else 0.5)
        if k == 150:
            assert learnt.bias == pytest.approx(0.03, abs=1e-4)
    assert abs(learnt.bias) < 0.03 * math.exp(-4.0) * 1.5
    repeated = SpeedBias()
    repeated.update(1.0, 0.0, 0.0, 0.0, 0.5)
    repeated.update(1.0, 5.0, 0.0, 0.0, 0.5)  # the same instant again: not a move
    assert repeated.elapsed == 0.0 and repeated.along == 0.0


def test_the_speed_less_its_bias_keeps_a_stop_the_sign_and_the_limit():
    from agvfmu.core.response import speed_less_bias

    assert speed_less_bias(0.5, 0.02, 1.0) == pytest.approx(0.48)
    assert speed_less_bias(-0.5, 0.02, 1.0) == pytest.approx(-0.52)  # the bias is along the heading
    assert speed_less_bias(0.03, -0.04, 1.0) == pytest.approx(0.07)  # slow speeds too (the final creep)
    assert speed_less_bias(0.0, 0.04, 1.0) == 0.0 and speed_less_bias(0.0, -0.04, 1.0) == 0.0  # a stop
    assert speed_less_bias(0.06, 0.08, 1.0) == 0.0  # never turned round
    assert speed_less_bias(0.99, -0.05, 1.0) == 1.0 and speed_less_bias(-0.99, 0.05, 1.0) == -1.0
