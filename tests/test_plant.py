"""The plant: exact for a zero-order hold, and each vehicle-response option doing its job."""

import math

import numpy as np
import pytest

from agvfmu.core import DiffDrivePlant, PlantOptions, Vehicle, arc_displacement, wheel_speeds
from agvfmu.core.kinematics import select_scalar
from agvfmu.core.plant import follow_dead_time

VEHICLE = Vehicle(wheel_radius=0.1, track_width=0.5)


def _run(plant, commands, steps):
    t = 0.0
    for (left, right), h in zip(commands, steps, strict=True):
        plant.step(t, h, left, right)
        t += h
    return plant


def test_ideal_plant_is_exact_for_any_step_size():
    left, right = wheel_speeds(0.3, 0.7, VEHICLE)
    one = DiffDrivePlant(0.2, -0.1, 0.5, VEHICLE)
    one.step(0.0, 7.0, left, right)
    many = DiffDrivePlant(0.2, -0.1, 0.5, VEHICLE)
    rng = np.random.default_rng(0)
    sizes = rng.uniform(0.1, 1.0, 40)
    sizes *= 7.0 / sizes.sum()
    _run(many, [(left, right)] * len(sizes), sizes)
    dx, dy = arc_displacement(0.5, 0.3 * 7.0, 0.7 * 7.0)
    expected = (0.2 + dx, -0.1 + dy, 0.5 + 0.7 * 7.0)
    assert (one.x, one.y, one.theta) == pytest.approx(expected, abs=1e-13)
    assert (many.x, many.y, many.theta) == pytest.approx(expected, abs=1e-12)


def test_dead_time_delays_the_command_exactly_even_off_the_step_grid():
    options = PlantOptions(dead_time=0.255)
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, options)
    left, right = wheel_speeds(0.5, 0.0, VEHICLE)
    for k in range(100):
        plant.step(k * 0.01, 0.01, left, right)
        if (k + 1) * 0.01 < 0.255 - 1e-12:
            assert plant.x == 0.0
    assert plant.x == pytest.approx(0.5 * (1.0 - 0.255), abs=1e-12)
    assert plant.velocity == pytest.approx((0.5, 0.0))


def test_initial_wheel_speeds_act_until_the_first_command_arrives():
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(dead_time=0.2, v0=0.3, omega0=0.0))
    assert plant.velocity == pytest.approx((0.3, 0.0))
    for k in range(20):
        plant.step(k * 0.01, 0.01, 0.0, 0.0)
    assert plant.x == pytest.approx(0.3 * 0.2)
    plant.step(0.2, 0.01, 0.0, 0.0)
    assert plant.x == pytest.approx(0.3 * 0.2)


def test_first_order_lag_follows_the_exponential():
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(wheel_lag=0.3))
    for k in range(30):
        plant.step(k * 0.01, 0.01, 10.0, 10.0)
    assert plant.wheels[0] == pytest.approx(10.0 * (1.0 - math.exp(-1.0)), rel=1e-12)
    # the distance is the integral of the exponential approach
    assert plant.x == pytest.approx(0.1 * 10.0 * (0.3 - 0.3 * (1 - math.exp(-1.0))), rel=1e-9)


def test_acceleration_limit_ramps_the_wheels():
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(wheel_accel_max=10.0))
    plant.step(0.0, 0.5, 20.0, 20.0)
    assert plant.wheels == pytest.approx((5.0, 5.0))
    assert plant.x == pytest.approx(0.1 * 0.5 * 10.0 * 0.5**2)
    plant.step(0.5, 2.0, 20.0, 20.0)
    assert plant.wheels == pytest.approx((20.0, 20.0))


def test_motor_limit_clips_each_wheel():
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(wheel_speed_max=5.0))
    plant.step(0.0, 1.0, -2.0, 9.0)
    assert plant.wheels == (-2.0, 5.0)


def test_noise_is_seeded_and_leaves_the_true_pose_alone():
    options = PlantOptions(noise_position_std=0.01, noise_heading_std=0.02, noise_seed=7)
    a = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, options)
    b = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, options)
    c = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(noise_position_std=0.01, noise_seed=8))
    ideal = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE)
    samples = []
    for k in range(2000):
        for p in (a, b, c, ideal):
            p.step(k * 0.01, 0.01, 3.0, 4.0)
        assert a.measured_pose == b.measured_pose != c.measured_pose
        samples.append(np.subtract(a.measured_pose, (a.x, a.y, a.theta)))
    assert (a.x, a.y, a.theta) == (ideal.x, ideal.y, ideal.theta)
    std = np.std(samples, axis=0)
    assert std == pytest.approx([0.01, 0.01, 0.02], rel=0.1)


def test_bad_step_input_is_refused_and_changes_nothing():
    plant = DiffDrivePlant(1.0, 2.0, 3.0, VEHICLE, PlantOptions(dead_time=0.1))
    before = plant.get_state()
    for args in ((0.0, 0.01, float("nan"), 1.0), (0.0, 0.01, 1.0, float("inf")), (0.0, 0.0, 1.0, 1.0)):
        with pytest.raises(ValueError):
            plant.step(*args)
        assert plant.get_state() == before


@pytest.mark.parametrize("field", ["wheel_lag", "dead_time", "wheel_accel_max", "noise_position_std"])
def test_negative_options_are_refused_naming_the_field(field):
    with pytest.raises(ValueError, match=rf"PlantOptions\.{field}"):
        PlantOptions(**{field: -0.1})


def test_state_round_trip_continues_identically():
    options = PlantOptions(
        wheel_lag=0.2,
        dead_time=0.13,
        wheel_accel_max=30.0,
        noise_position_std=0.01,
        noise_heading_std=0.01,
        noise_seed=3,
    )
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, options)
    for k in range(50):
        plant.step(k * 0.01, 0.01, 5.0 + k, 7.0)
    saved = plant.get_state()
    first = []
    for k in range(50, 80):
        plant.step(k * 0.01, 0.01, 3.0, -2.0)
        first.append(plant.measured_pose)
    plant.set_state(saved)
    again = []
    for k in range(50, 80):
        plant.step(k * 0.01, 0.01, 3.0, -2.0)
        again.append(plant.measured_pose)
    assert first == again


def test_every_switching_instant_inside_one_long_step_is_hit():
    # commands at 0, 0.1 and 0.11 s act at 0.25, 0.35 and 0.36 s: all three inside the last step
    plant = DiffDrivePlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(dead_time=0.25, v0=0.1))
    speeds = (0.2, 0.4, 0.8)
    for t, h, v in zip((0.0, 0.1, 0.11), (0.1, 0.01, 0.39), speeds, strict=True):
        left, right = wheel_speeds(v, 0.0, VEHICLE)
        plant.step(t, h, left, right)
    assert plant.x == pytest.approx(0.1 * 0.25 + 0.2 * 0.1 + 0.4 * 0.01 + 0.8 * 0.14, rel=1e-12)
    assert plant.velocity == pytest.approx((0.8, 0.0))


@pytest.mark.parametrize("kind", ["float", "array"])
def test_the_dead_time_schedule_splits_each_run_at_its_own_instants(kind):
    """follow_dead_time on floats and on arrays: the segments and the target of each."""
    due_times = {"float": [[0.004, 0.0083]], "array": [[0.004, 0.0083], [math.inf], [0.0, 0.01 + 1e-12]]}[
        kind
    ]
    runs = len(due_times)
    queues = [list(d) for d in due_times]
    acting = [0] * runs  # commands promoted so far, per run
    pieces = [[] for _ in range(runs)]  # (length, commands acting) per run

    def next_due():
        due = [q[0] if q else math.inf for q in queues]
        return due[0] if kind == "float" else np.array(due)

    def promote(mask):
        for i in range(runs):
            if np.broadcast_to(mask, (runs,))[i]:
                queues[i].pop(0)
                acting[i] += 1

    def advance(dt, mask):
        for i in range(runs):
            if np.broadcast_to(mask, (runs,))[i]:
                pieces[i].append((float(np.broadcast_to(dt, (runs,))[i]), acting[i]))

    ops = (bool, min, select_scalar) if kind == "float" else (np.any, np.minimum, np.where)
    follow_dead_time(0.0, 0.01, 0.01, next_due, promote, advance, *ops)
    expected = [
        [(0.004, 0), (0.0043, 1), (0.0017, 2)],  # two switches inside the step
        [(0.01, 0)],  # nothing due: one segment
        [(0.01, 1)],  # due at the start acts from the start; due within 1e-9 h of the end: no split
    ]
    for i in range(runs):
        assert [c for _, c in pieces[i]] == [c for _, c in expected[i]], i
        np.testing.assert_allclose([d for d, _ in pieces[i]], [d for d, _ in expected[i]], rtol=1e-12)
    assert acting == [2, 0, 2][:runs]
