"""Gain tuning: better than the paper's gains within the wheel limit, the same on Dask, usable output."""

import dataclasses
import logging
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from agvfmu.cli.main import app
from agvfmu.sim.batch import BatchRuns, simulate_batch
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.tools.tuning import TuningOptions, evaluate_gains, run_costs, scenario_toml, tune, write_outputs

CIRCLE = load_scenario("paper-circle")
PAPER = (1.4, 1.4, 25.0, 5.0)
# DESIGN section 8's vehicle: 0.25 s dead time and 0.3 s wheel lag, on a faster circle, starting near it
LAGGY = CIRCLE.replace(
    reference={"v_ref0": 0.5, "omega_ref0": 0.25},
    plant={"dead_time": 0.25, "wheel_lag": 0.3, "x0": 0.9, "y0": 0.05, "theta0": 1.67},
)


@pytest.fixture(scope="module")
def circle_tuning():
    return tune(CIRCLE, TuningOptions(budget=96, family_size=6, seed=3))


def test_tuned_gains_cost_strictly_less_than_the_papers_within_the_wheel_limit(circle_tuning, tmp_path):
    result = circle_tuning
    assert result.baseline.gains == PAPER
    assert result.tuned.cost < result.baseline.cost
    assert result.wheel_limit == 20.0  # paper-circle sets no limit: the documented default
    assert result.tuned.within_limit and result.tuned.peak_wheel <= 20.0 + 1e-9
    assert result.baseline.saturation_time > 0.0  # the paper's gains do hit a 20 rad/s limit
    # the figures in the result are the family's, recomputed independently
    options = result.options
    again = evaluate_gains(CIRCLE, np.array([result.tuned.gains, PAPER]), options)
    np.testing.assert_allclose(again, [result.tuned.cost, result.baseline.cost], rtol=1e-12)
    paths = write_outputs(result, tmp_path)
    report = paths["report"].read_text()
    lower = result.baseline.cost - result.tuned.cost
    assert f"{lower:.4f} lower ({100.0 * result.improvement:.1f} %)" in report
    assert f"{result.tuned.cost:.4f}" in report and f"{result.baseline.cost:.4f}" in report
    assert "never saturated" in report
    assert paths["plot"].stat().st_size > 10_000


def test_tuned_scenario_file_is_a_complete_scenario_that_simulate_takes(circle_tuning, tmp_path):
    paths = write_outputs(circle_tuning, tmp_path)
    assert paths["toml"].name == "paper-circle-tuned.toml"
    loaded = load_scenario(paths["toml"])
    expected = circle_tuning.tuned_scenario()
    assert loaded.name == "paper-circle-tuned"
    for section in ("reference", "tracker", "plant"):
        assert dict(getattr(loaded, section)) == dict(getattr(expected, section)), section
    assert loaded.gains().k3 == circle_tuning.tuned.gains[2]
    assert loaded.tracker["wheel_speed_max"] == 20.0
    # the nominal run of the tuned scenario, per run, is the tuning's nominal run
    m = simulate(loaded).metrics()
    assert m.settling_y == circle_tuning.tuned.settling_y and m.peak_wheel <= 20.0
    done = CliRunner().invoke(
        app, ["simulate", str(paths["toml"]), "--in-process", "--out", str(tmp_path / "sim")]
    )
    assert done.exit_code == 0, done.output
    assert (tmp_path / "sim" / "paper-circle-tuned.csv").is_file()


def test_a_route_scenario_round_trips_through_toml(tmp_path):
    route = load_scenario("warehouse-route").replace(plant={"noise_seed": 4, "dead_time": 0.1})
    path = tmp_path / "route.toml"
    path.write_text(scenario_toml(route, "a comment\non two lines"))
    loaded = load_scenario(path)
    for section in ("reference", "tracker", "plant"):
        assert dict(getattr(loaded, section)) == dict(getattr(route, section))
    assert (loaded.stop_time, loaded.step) == (route.stop_time, route.step)


def test_gains_for_a_laggy_vehicle_hold_where_the_papers_diverge():
    # no wheel limit, as in the scenario: the paper's gains blow up (errors beyond 1 km)
    assert simulate_batch(BatchRuns.from_scenarios([LAGGY]), 0.01, 20.0).diverged[0]
    result = tune(LAGGY, TuningOptions(budget=64, family_size=4, seed=0))
    assert result.tuned.diverged == 0 and result.tuned.within_limit
    assert result.tuned.cost < 0.1 * result.baseline.cost
    # with the tracker unlimited as in the scenario (the tuned gains never reach the limit)
    k1, k2, k3, k4 = result.tuned.gains
    run = simulate(LAGGY.replace(tracker={"k1": k1, "k2": k2, "k3": k3, "k4": k4}))
    assert max(abs(run["x_e"][-1]), abs(run["y_e"][-1])) < 0.005 and abs(run["theta_e"][-1]) < 0.005
    assert math.isfinite(run.metrics().settling)


def test_the_same_seed_gives_the_same_result_on_a_two_worker_dask_cluster():
    from distributed import Client, LocalCluster

    options = TuningOptions(budget=48, family_size=4, seed=11, batch_size=20)
    serial = tune(CIRCLE, options)
    cluster = LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    try:
        with Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
            progress = []
            distributed = tune(CIRCLE, options, client=client, progress=progress.append)
            assert sum(progress) == pytest.approx(distributed.evaluations)
    finally:
        cluster.close()
    assert distributed.tuned.gains == serial.tuned.gains
    assert distributed.history == serial.history
    assert distributed.tuned.cost == serial.tuned.cost


def test_cost_is_the_documented_sum_and_divergence_costs_the_penalty():
    options = TuningOptions(
        effort_weight=0.01, saturation_weight=7.0, saturation_cost=3.0, diverged_cost=500.0
    )
    runs = BatchRuns.from_scenarios(
        [CIRCLE.replace(tracker={"wheel_speed_max": 20.0}), LAGGY.replace(tracker={"wheel_speed_max": 0.0})]
    )
    result = simulate_batch(runs, 0.01, 20.0)
    costs = run_costs(result, options)
    expected = (
        result.iae_x[0]
        + result.iae_y[0]
        + result.iae_theta[0]
        + 0.01 * result.effort[0]
        + 7.0 * result.saturation_time[0]
        + 3.0
    )
    assert costs[0] == pytest.approx(expected, rel=1e-12) and result.saturation_time[0] > 0.0
    assert result.diverged[1] and costs[1] == 500.0


def test_tuning_options_are_checked():
    with pytest.raises(ValueError, match="budget"):
        TuningOptions(budget=0)
    with pytest.raises(ValueError, match="wheel_limit"):
        TuningOptions(wheel_limit=-1.0)
    assert dataclasses.replace(TuningOptions(), wheel_limit=5.0).limit_for(CIRCLE) == 5.0


@pytest.mark.parametrize(
    "args, message",
    [
        (["tune", "no-such-scenario", "--serial"], "no scenario"),
        (["tune", "paper-circle", "--budget", "0", "--serial"], "budget"),
        (["tune", "paper-circle", "--scheduler", "127.0.0.1:1"], "tcp://HOST:PORT"),
        (["tune", "paper-circle", "--scheduler", "tcp://127.0.0.1:1", "--budget", "4"], "cannot reach"),
    ],
)
def test_bad_tune_input_is_one_readable_line(args, message, tmp_path):
    done = CliRunner().invoke(app, [*args, "--out", str(tmp_path)])
    assert done.exit_code == 1
    assert message in done.output
    assert "Traceback" not in done.output


def test_tune_command_writes_the_three_files(tmp_path):
    done = CliRunner().invoke(
        app,
        ["tune", "paper-circle", "--budget", "32", "--family-size", "3", "--serial", "--out", str(tmp_path)],
    )
    assert done.exit_code == 0, done.output
    for name in ("paper-circle-tuned.toml", "paper-circle-tuning.md", "paper-circle-tuning.png"):
        assert (tmp_path / name).is_file(), name
    assert "% lower" in done.output
