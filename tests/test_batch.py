"""The batch simulator agrees with the per-run simulation, run by run, and measures what it says."""

import math

import numpy as np
import pytest

from agvfmu.sim.batch import BatchRuns, simulate_batch
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate

CIRCLE = load_scenario("paper-circle")


def _family():
    """Runs that differ in everything a run can differ in, mixed in one batch."""
    return [
        load_scenario("paper-circle"),
        load_scenario("paper-linear"),
        load_scenario("straight-line"),
        load_scenario("warehouse-route"),
        CIRCLE.replace(plant={"dead_time": 0.123}),
        CIRCLE.replace(plant={"dead_time": 0.25, "wheel_lag": 0.3, "x0": 0.9, "y0": 0.05, "theta0": 1.67}),
        CIRCLE.replace(plant={"wheel_lag": 0.3}),
        CIRCLE.replace(plant={"wheel_accel_max": 5.0}),
        CIRCLE.replace(
            plant={"wheel_accel_max": 20.0, "wheel_lag": 0.1, "dead_time": 0.037, "internal_step": 0.003}
        ),
        CIRCLE.replace(plant={"wheel_speed_max": 15.0}),
        CIRCLE.replace(tracker={"wheel_speed_max": 12.0}, plant={"dead_time": 0.25, "wheel_lag": 0.3}),
        CIRCLE.replace(
            tracker={"k1": 2.0, "k2": 0.7, "k3": 7.0, "k4": 3.0},
            plant={"x0": 0.2, "theta0": 0.5, "v0": 0.0, "omega0": 0.0, "wheel_radius": 0.12},
        ),
        CIRCLE.replace(reference={"v_ref0": 0.4, "omega_ref0": -0.3, "theta_ref0": 7.0}),
        # a dead time shorter than a step (a command acts inside the step it is given in), and
        # one within the 1e-9 h tolerance of the grid (no split of a step in two)
        CIRCLE.replace(plant={"dead_time": 0.004, "wheel_lag": 0.05}),
        CIRCLE.replace(plant={"dead_time": 0.02 + 5e-12, "wheel_accel_max": 30.0}),
    ]


@pytest.fixture(scope="module")
def family_batch():
    scenarios = _family()
    return scenarios, simulate_batch(BatchRuns.from_scenarios(scenarios), 0.01, 20.0, keep_trajectories=True)


def test_batch_agrees_with_per_run_simulation_run_by_run(family_batch):
    scenarios, batch = family_batch
    assert batch.size == len(scenarios)
    for i, scenario in enumerate(scenarios):
        alone = simulate(scenario, 0.01, 20.0)
        mine = batch.run(i)
        assert mine.data.shape == alone.data.shape
        np.testing.assert_allclose(mine.data, alone.data, rtol=0, atol=1e-9, err_msg=f"run {i}")
        np.testing.assert_array_equal(mine.saturated, alone.saturated)
        assert batch.metrics(i) == alone.metrics(), f"run {i}"
        assert not batch.diverged[i]


def test_the_family_really_exercises_the_options(family_batch):
    """Guard against a family that agrees because every run is the ideal plant."""
    scenarios, batch = family_batch
    ideal = simulate(CIRCLE, 0.01, 20.0)
    for i in (4, 5, 6, 7, 8, 9, 13, 14):
        assert np.max(np.abs(batch.run(i)["x"] - ideal["x"])) > 1e-3, i
    assert batch.saturation_time[10] > 0.0 and batch.saturation_time[0] == 0.0


def test_integrals_peaks_and_saturation_time_match_the_trajectories(family_batch):
    scenarios, batch = family_batch
    h = 0.01
    for i, scenario in enumerate(scenarios):
        run = batch.run(i)
        t = run["time"]
        for name, column in (("iae_x", "x_e"), ("iae_y", "y_e"), ("iae_theta", "theta_e")):
            assert getattr(batch, name)[i] == pytest.approx(np.trapezoid(np.abs(run[column]), t), rel=1e-12)
        vehicle = scenario.tracker_vehicle()
        ref_left = (run["v_ref"] - 0.5 * run["omega_ref"] * vehicle.track_width) / vehicle.wheel_radius
        ref_right = (run["v_ref"] + 0.5 * run["omega_ref"] * vehicle.track_width) / vehicle.wheel_radius
        deviation = (run["omega_left"] - ref_left) ** 2 + (run["omega_right"] - ref_right) ** 2
        assert batch.effort[i] == pytest.approx(np.trapezoid(deviation, t), rel=1e-9)
        assert batch.saturation_time[i] == pytest.approx(h * np.count_nonzero(run.saturated[:-1]), abs=1e-12)


def test_a_run_gives_the_same_result_alone_and_in_a_batch(family_batch):
    scenarios, batch = family_batch
    alone = simulate_batch(BatchRuns.from_scenarios([scenarios[8]]), 0.01, 20.0, keep_trajectories=True)
    np.testing.assert_array_equal(alone.run(0).data, batch.run(8).data)


def test_per_run_gains_and_poses_of_one_scenario():
    gains = np.array([[1.4, 1.4, 25.0, 5.0], [3.0, 3.0, 10.0, 4.0], [0.5, 2.0, 5.0, 1.0]])
    poses = np.array([[0.5, 0.3, 2.1], [1.2, -0.2, 1.0], [0.9, 0.1, -3.0]])
    scenario = CIRCLE.replace(plant={"dead_time": 0.05, "wheel_lag": 0.1})
    batch = simulate_batch(
        BatchRuns.like(scenario, gains=gains, pose0=poses), 0.01, 5.0, keep_trajectories=True
    )
    for i in range(3):
        k1, k2, k3, k4 = gains[i]
        one = scenario.replace(
            tracker={"k1": k1, "k2": k2, "k3": k3, "k4": k4},
            plant={"x0": poses[i, 0], "y0": poses[i, 1], "theta0": poses[i, 2]},
        )
        np.testing.assert_allclose(batch.run(i).data, simulate(one, 0.01, 5.0).data, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_a_diverging_run_is_flagged_and_leaves_the_others_alone():
    laggy = CIRCLE.replace(
        reference={"v_ref0": 0.5, "omega_ref0": 0.25}, plant={"dead_time": 0.25, "wheel_lag": 0.3}
    )
    alone = simulate(laggy)  # the per-run loop stops at the first row out of bounds
    assert alone.diverged_at is not None and alone["time"][-1] == alone.diverged_at
    batch = simulate_batch(BatchRuns.from_scenarios([laggy, CIRCLE]), 0.01, 20.0)
    assert batch.diverged.tolist() == [True, False]
    assert batch.metrics(1) == simulate(CIRCLE).metrics()


def test_noise_has_the_standard_deviation_asked_for_and_is_seeded():
    noisy = CIRCLE.replace(plant={"noise_position_std": 0.01, "noise_heading_std": 0.002, "noise_seed": 7})
    runs = BatchRuns.from_scenarios([noisy] * 4)
    a = simulate_batch(runs, 0.01, 20.0, keep_trajectories=True)
    b = simulate_batch(runs, 0.01, 20.0, keep_trajectories=True)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    clean = simulate(CIRCLE, 0.01, 20.0)
    # late in the run the loop has settled, so the measured pose is the true pose plus noise
    late = clean["time"] > 10.0
    x_noise = a.run(0)["x"][late] - clean["x"][late]
    assert 0.008 < np.std(x_noise) < 0.012
    assert not np.array_equal(a.run(0)["x"], a.run(1)["x"])  # each run has its own draws


def test_settling_is_infinite_for_a_run_that_never_settles():
    slow = CIRCLE.replace(tracker={"k1": 0.01, "k2": 0.01, "k3": 0.1, "k4": 0.01})
    batch = simulate_batch(BatchRuns.from_scenarios([slow]), 0.01, 2.0)
    assert math.isinf(batch.settling[0])
    assert batch.metrics(0) == simulate(slow, 0.01, 2.0).metrics()


@pytest.mark.parametrize(
    "gains, message",
    [([[1.0, 1.0, -1.0, 1.0]], "gains"), ([[1.0, 1.0, float("nan"), 1.0]], "gains")],
)
def test_bad_runs_are_refused(gains, message):
    with pytest.raises(ValueError, match=message):
        BatchRuns.like(CIRCLE, gains=np.array(gains))


def test_a_time_grid_that_does_not_fit_is_refused():
    with pytest.raises(ValueError, match="whole number"):
        simulate_batch(BatchRuns.like(CIRCLE, n=2), 0.03, 20.0)
