"""Tuning over several scenarios at once (legs) and the cost's convergence term."""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from agvfmu.cli.main import app
from agvfmu.sim.batch import BatchRuns, simulate_batch
from agvfmu.sim.scenarios import load_scenario
from agvfmu.tools.tuning import TuningOptions, tuning_legs
from agvfmu.tools.tuning.search import (
    _family_runs,
    evaluate_gains,
    run_costs,
    simulate_family,
    tracking_costs,
)

GAINS = np.array([[0.5, 1.0, 4.0, 3.0], [0.1, 2.2, 2.3, 4.5]])


def test_the_late_integral_is_the_position_errors_trapezoid_from_its_start() -> None:
    # kills: the late integral's end points weighted h (not h / 2); its start one step off
    circle = load_scenario("paper-circle")
    runs = BatchRuns.like(circle, gains=GAINS)
    result = simulate_batch(runs, 0.01, 6.0, keep_trajectories=True, late_after=2.5)
    assert result.iae_late is not None and result.trajectories is not None
    for i in range(2):
        run = result.run(i)
        after = run["time"] >= 2.5 - 1e-12
        error = np.hypot(run["x_e"][after], run["y_e"][after])
        expected = float(np.sum(0.5 * (error[1:] + error[:-1])) * 0.01)
        assert result.iae_late[i] == pytest.approx(expected, rel=1e-12, abs=1e-15)
    never = simulate_batch(runs, 0.01, 6.0)
    assert never.iae_late is not None and np.all(never.iae_late == 0.0)


def test_the_convergence_weight_adds_the_late_integral_to_the_tracking_cost() -> None:
    # kills: convergence_weight read but not applied; the late integral not started at converged_after
    circle = load_scenario("paper-circle")
    plain = TuningOptions(family_size=2, stop_time=6.0, converged_after=3.0)
    weighted = TuningOptions(family_size=2, stop_time=6.0, converged_after=3.0, convergence_weight=7.0)
    poses = np.tile([circle.plant[k] for k in ("x0", "y0", "theta0")], (2, 1))
    result = simulate_family(circle, GAINS, poses, weighted)
    assert result.iae_late is not None and np.all(result.iae_late > 0.0)
    expected = tracking_costs(result, plain) + 7.0 * result.iae_late
    assert np.allclose(tracking_costs(result, weighted), expected, rtol=1e-14)
    late = simulate_batch(BatchRuns.like(circle, gains=GAINS, pose0=poses), 0.01, 6.0, late_after=3.0)
    assert np.allclose(result.iae_late, late.iae_late, rtol=1e-14)


def test_a_legs_runs_join_the_family_cost_with_the_first_scenarios_vehicle() -> None:
    # kills: evaluate_gains ignoring its legs; a leg keeping its own wheel limit
    route = load_scenario("models/tuning/field-family.toml")
    circle = load_scenario("paper-circle")
    # no pinned-commands stop here (these gains saturate the wheels for seconds): the costs alone
    options = TuningOptions(
        family_size=2, stop_time=4.0, position_spread=0.3, heading_spread=0.3, pinned_time=math.inf
    )
    (leg,) = tuning_legs(route, [circle])[1:]
    assert leg.reference == circle.reference and leg.family == route.family
    assert leg.tracker["wheel_speed_max"] == route.tracker["wheel_speed_max"] == 15.0
    assert leg.plant["x0"] == circle.plant["x0"] and leg.plant["wheel_speed_max"] == 15.0
    costs = []
    for scenario in (route, leg):
        poses, responses = _family_runs(scenario, options)
        assert len(responses) == 2 * len(route.family)
        rows = np.tile(GAINS[1], (poses.shape[0], 1))
        costs.append(run_costs(simulate_family(scenario, rows, poses, options, responses=responses), options))
    joined = float(np.mean(np.concatenate(costs)))
    found = evaluate_gains(route, GAINS[1:], options, legs=[leg])
    assert found[0] == pytest.approx(joined, rel=1e-12)
    assert abs(joined - float(np.mean(costs[0]))) > 1e-3  # the leg changed the cost


@pytest.mark.slow
def test_tune_with_a_leg_and_the_convergence_term_reports_both(tmp_path) -> None:
    # kills: --also or --convergence-weight not passed on to the tuning
    done = CliRunner().invoke(
        app,
        ["tune", "paper-circle", "--budget", "32", "--family-size", "2", "--serial", "--out", str(tmp_path),
         "--also", "straight-line", "--convergence-weight", "5"],
    )  # fmt: skip
    assert done.exit_code == 0, done.output
    report = (tmp_path / "paper-circle-tuning.md").read_text(encoding="utf-8")
    assert "Further scenarios in the family" in report and "- straight-line (" in report
    assert "| paper-circle on straight-line |" in report
    assert "5 * IAE(position error after 10 s)" in report
    assert "(128 closed-loop runs)" in report  # 32 candidates x (2 starts x 2 scenarios)
