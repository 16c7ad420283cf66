"""The closed loop in-process: the paper's experiments converge, so does a straight line."""

import dataclasses
import math

import numpy as np
import pytest

from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import COLUMNS, SimulationResult, read_csv, simulate, step_count


@pytest.mark.parametrize("name", ["paper-linear", "paper-circle", "straight-line"])
@pytest.mark.parametrize("step", [0.01, 0.001])
def test_experiments_converge_to_below_a_micrometre(name, step):
    result = simulate(load_scenario(name), step=step)
    assert result["time"][-1] == pytest.approx(20.0, abs=1e-12)
    assert len(result["time"]) == round(20.0 / step) + 1
    for column in ("x_e", "y_e", "theta_e"):
        assert abs(result[column][-1]) < 1e-6, column
    # and the errors start large: these runs do converge from somewhere
    assert max(abs(result["x_e"][0]), abs(result["y_e"][0])) > 0.2


def test_paper_circle_matches_what_the_design_notes_measured():
    """DESIGN section 5: the circle case peaks near 4 m/s and 4 rad/s with its gains."""
    m = simulate(load_scenario("paper-circle")).metrics()
    assert 3.5 < m.peak_v < 4.5 and 3.5 < m.peak_omega < 4.5
    assert m.settling < 6.0


def test_warehouse_route_is_tracked_through_its_joins():
    result = simulate(load_scenario("warehouse-route"))
    t = result["time"]
    after = t > 6.0
    position_error = np.hypot(result["x_e"][after], result["y_e"][after])
    assert position_error.max() < 0.01
    assert np.abs(result["theta_e"][after]).max() < 0.05
    # the reference does stop at the end of the route
    assert result["v_ref"][-1] == 0.0


def test_a_heading_error_across_pi_is_closed_the_short_way():
    scenario = load_scenario("paper-circle").replace(
        reference={
            "theta_ref0": math.radians(179.0),
            "v_ref0": 0.0,
            "omega_ref0": 0.0,
            "x_ref0": 0.0,
            "y_ref0": 0.0,
        },
        plant={"theta0": math.radians(-179.0), "x0": 0.0, "y0": 0.0},
    )
    result = simulate(scenario, stop_time=5.0)
    turned = result["theta"][-1] - result["theta"][0]
    assert turned == pytest.approx(math.radians(-2.0), abs=1e-6)


def _settling_of(x_e):
    """Settling time of x_e in a run of rows that are zero but for x_e and the time."""
    data = np.zeros((len(x_e), len(COLUMNS)))
    data[:, COLUMNS.index("time")] = np.arange(len(x_e), dtype=float)
    data[:, COLUMNS.index("x_e")] = x_e
    return SimulationResult("rows", data, np.zeros(len(x_e), dtype=bool)).metrics().settling_x


def test_settling_time_is_the_last_exit_from_the_band():
    assert _settling_of([1, 0.01, 1, 0.01, 0.0, 0.0]) == 3.0
    assert _settling_of([0.0] * 6) == 0.0
    assert _settling_of([1.0] * 6) == math.inf
    assert _settling_of([0.0, float("nan"), 0.0, 0.0]) == 2.0  # a non-finite error is outside the band


@pytest.mark.parametrize("stop, step", [(20.0, 0.03), (0.0, 0.01), (20.0, -0.01), (20.0, float("nan"))])
def test_a_time_grid_that_does_not_fit_is_refused(stop, step):
    with pytest.raises(ValueError):
        step_count(stop, step)


def test_csv_round_trip_keeps_every_digit(tmp_path):
    result = simulate(load_scenario("paper-linear"), stop_time=1.0)
    path = result.to_csv(tmp_path / "run.csv")
    assert path.read_text().splitlines()[0] == ",".join(COLUMNS)
    np.testing.assert_array_equal(read_csv(path), result.data)


def test_a_diverging_run_stops_at_its_first_bad_row_in_process_and_through_the_fmus(fmu_dir):
    from agvfmu.sim.cosim import cosimulate
    from agvfmu.sim.simulation import divergence_bounds

    scenario = load_scenario("paper-circle")
    alone = simulate(scenario, step=0.5)  # far too coarse a step for these gains: it blows up
    through = cosimulate(scenario, fmu_dir, step=0.5)
    assert alone.diverged_at is not None and alone.diverged_at == through.diverged_at
    np.testing.assert_array_equal(alone.data, through.data)
    last = alone.data[-1]
    assert last[0] == alone.diverged_at
    bounds = divergence_bounds(alone.data)
    bad = ~np.isfinite(last).all() or np.hypot(alone["x_e"][-1], alone["y_e"][-1]) > bounds[-1]
    assert bad
    before = alone.data[:-1]  # every row before it was still within the bound
    assert np.isfinite(before).all()
    assert np.all(np.hypot(before[:, COLUMNS.index("x_e")], before[:, COLUMNS.index("y_e")]) <= bounds[:-1])
    assert simulate(scenario).diverged_at is None


@pytest.mark.slow
def test_the_recorder_keeps_exact_metrics_with_a_bounded_number_of_rows(tmp_path):
    from agvfmu.sim.simulation import Recorder

    scenario = load_scenario("paper-circle")
    full = simulate(scenario, step=0.001)
    csv_path = tmp_path / "run.csv"
    seen = []
    bounded = simulate(
        scenario,
        step=0.001,
        recorder=lambda total: Recorder(scenario.name, total, csv_path, keep=500, progress=seen.append),
    )
    assert len(bounded.data) <= 501 and bounded.data[-1][0] == full.data[-1][0]
    assert bounded.metrics() == full.metrics()  # computed over all 20,001 rows, not the 500 kept
    np.testing.assert_array_equal(read_csv(csv_path), full.data)  # every row streamed to the CSV
    assert not (tmp_path / "run.csv.part").exists()
    assert seen == sorted(seen) and seen[-1] == 1.0 and 100 <= len(seen) <= 250


def test_a_failed_run_leaves_no_half_written_csv(tmp_path):
    from agvfmu.sim.simulation import Recorder

    class Interrupted(Exception):
        pass

    def interrupt(fraction):
        if fraction > 0.5:
            raise Interrupted  # as a KeyboardInterrupt half-way would

    scenario = load_scenario("paper-circle")
    with pytest.raises(Interrupted):
        simulate(
            scenario, recorder=lambda n: Recorder(scenario.name, n, tmp_path / "run.csv", progress=interrupt)
        )
    assert list(tmp_path.iterdir()) == []


def test_the_csv_has_the_saturation_flag_and_the_plants_actual_velocity(fmu_dir):
    from agvfmu.core import body_velocity
    from agvfmu.sim.cosim import cosimulate

    scenario = load_scenario("paper-circle").replace(
        tracker={"wheel_speed_max": 20.0}, plant={"wheel_lag": 0.1, "v0": 0.3, "omega0": 0.4}
    )
    for result in (simulate(scenario, stop_time=5.0), cosimulate(scenario, fmu_dir, stop_time=5.0)):
        assert COLUMNS[-3:] == ("saturated", "v", "omega")
        np.testing.assert_array_equal(result["saturated"].astype(bool), result.saturated)
        assert result.saturated.any() and not result.saturated.all()
        # the plant starts at its own v0, omega0 and then lags behind the commanded wheels
        assert (result["v"][0], result["omega"][0]) == pytest.approx((0.3, 0.4), abs=1e-12)
        applied_v, _ = body_velocity(result["omega_left"], result["omega_right"], scenario.tracker_vehicle())
        assert np.max(np.abs(result["v"][1:] - applied_v[:-1])) > 1e-3  # lag: actual is not the command
        assert np.max(np.abs(result["v"][-50:] - applied_v[-50:])) < 1e-3  # but follows it when settled


def test_divergence_is_judged_against_the_size_of_the_trajectory():
    from agvfmu.sim.simulation import DIVERGENCE_BOUND, Recorder, divergence_bound, divergence_bounds

    def row(t, error, x_ref=1.0, y_ref=0.0):
        values = dict.fromkeys(COLUMNS, 0.0)
        values.update(time=t, x_ref=x_ref, y_ref=y_ref, x=0.5, y=0.3, x_e=error)
        return tuple(values[c] for c in COLUMNS)

    # 57 m off a 1 m circle: diverged, though within the absolute bound of 100 m
    circle = Recorder("circle", 10)
    for k, angle in enumerate(np.linspace(0.0, 2.0 * np.pi, 8)):
        assert circle.add(row(0.1 * k, 0.5, np.cos(angle), np.sin(angle)), False)
    assert not circle.add(row(0.8, 57.0), False) and circle.diverged_at == 0.8
    assert 57.0 < DIVERGENCE_BOUND
    # the same error on a trajectory 10 m across is not, and the bound is never above 100 m
    route = Recorder("route", 3)
    assert route.add(row(0.0, 1.0, 0.0, 0.0), False) and route.add(row(0.1, 1.0, 6.0, 8.0), False)
    assert route.add(row(0.2, 57.0, 6.0, 8.0), False) and route.diverged_at is None
    assert divergence_bound(1e6) == DIVERGENCE_BOUND and divergence_bound(0.0) == 1.0
    rows = np.array([row(0.0, 0.0, 0.0, 0.0), row(0.1, 0.0, 3.0, 4.0)])
    assert np.allclose(divergence_bounds(rows), [10 * np.hypot(0.5, 0.3), 10 * np.hypot(3.0, 4.0)])


def test_the_peaks_driven_are_what_the_plant_did_not_what_the_law_asked():
    scenario = load_scenario("paper-circle")
    limited = scenario.replace(tracker={"wheel_speed_max": 20.0}, plant={"wheel_speed_max": 20.0})
    run = simulate(limited)
    asked, driven = run.metrics(), run.driven()
    r = scenario.tracker_vehicle().wheel_radius
    assert asked.peak_v > 3.5  # the law asks for about 4 m/s
    assert driven[0] <= r * 20.0 + 1e-9 < asked.peak_v  # the wheels cannot give more than 2 m/s
    assert driven == pytest.approx((np.abs(run["v"]).max(), np.abs(run["omega"]).max()))
    replayed = dataclasses.replace(run, exact_driven=None)
    assert replayed.driven() == pytest.approx(driven)
