"""Gain tuning: measured per run, on the tracking cost alone, against the paper's gains.

The search minimises a family cost whose wheel-limit penalty the paper's gains pay on the
circle, and the paper's gains seed it, so "the tuned gains cost less" holds by construction.
These tests compare on what the seed does not win by construction: the tracking cost alone,
settling and saturation, each measured here on runs of the per-run simulation
(:func:`agvfmu.sim.simulation.simulate`), not through ``evaluate_gains`` or the batch
simulator; and on the laggy circle, where the paper's gains diverge.
"""

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np
import pytest
import tomllib
from typer.testing import CliRunner

from agvfmu.cli.main import app
from agvfmu.paths import models_dir
from agvfmu.sim.batch import BatchRuns, simulate_batch
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.tools.tuning import (
    TuningOptions,
    family_poses,
    run_costs,
    scenario_toml,
    tracking_costs,
    tune,
    write_outputs,
)
from agvfmu.tools.tuning.report import changes

CIRCLE = load_scenario("paper-circle")
PAPER = (1.4, 1.4, 25.0, 5.0)
# DESIGN section 8's vehicle: 0.25 s dead time and 0.3 s wheel lag, on a faster circle, starting near it
LAGGY = load_scenario(models_dir() / "tuning" / "laggy-circle.toml")


@dataclass(frozen=True)
class Measured:
    """One run of the per-run simulation, measured in this file."""

    tracking: float  # IAE(x_e) + IAE(y_e) + IAE(theta_e) + effort_weight * effort; inf if it diverged
    settling: float  # s, all three errors
    saturation_time: float  # s
    peak_wheel: float  # rad/s
    final_error: float  # largest |x_e|, |y_e|, |theta_e| at the end


def _measure(scenario, gains, pose, limit, effort_weight=1e-3):
    k1, k2, k3, k4 = (float(g) for g in gains)
    one = scenario.replace(
        tracker={"k1": k1, "k2": k2, "k3": k3, "k4": k4, "wheel_speed_max": limit},
        plant={"x0": pose[0], "y0": pose[1], "theta0": pose[2]},
    )
    try:
        run = simulate(one)
    except ValueError:  # the per-run plant refuses the non-finite command of a diverged loop
        run = None
    if run is None or run.diverged_at is not None:  # or the error passed DIVERGENCE_BOUND (100 m)
        return Measured(math.inf, math.inf, math.nan, math.inf, math.inf)
    t = run["time"]
    iae = sum(np.trapezoid(np.abs(run[column]), t) for column in ("x_e", "y_e", "theta_e"))
    vehicle = one.tracker_vehicle()
    ref_left = (run["v_ref"] - 0.5 * run["omega_ref"] * vehicle.track_width) / vehicle.wheel_radius
    ref_right = (run["v_ref"] + 0.5 * run["omega_ref"] * vehicle.track_width) / vehicle.wheel_radius
    effort = np.trapezoid((run["omega_left"] - ref_left) ** 2 + (run["omega_right"] - ref_right) ** 2, t)
    m = run.metrics()
    return Measured(
        tracking=float(iae + effort_weight * effort),
        settling=max(m.settling_x, m.settling_y, m.settling_theta),
        saturation_time=one.step * np.count_nonzero(run.saturated[:-1]),
        peak_wheel=float(np.max(np.maximum(np.abs(run["omega_left"]), np.abs(run["omega_right"])))),
        final_error=max(abs(run["x_e"][-1]), abs(run["y_e"][-1]), abs(run["theta_e"][-1])),
    )


def _family(scenario, gains, poses, limit):
    return [_measure(scenario, gains, pose, limit) for pose in poses]


def _verdict_lines(report):
    """The report's "Improved: ..." and "Worse: ..." lines, by their first word."""
    return {
        line.split(":")[0]: line for line in report.splitlines() if line.startswith(("Improved", "Worse"))
    }


@pytest.fixture(scope="module")
def circle_tuning():
    return tune(CIRCLE, TuningOptions(budget=96, family_size=6, seed=3))


@pytest.fixture(scope="module")
def circle_outputs(circle_tuning, tmp_path_factory):
    return write_outputs(circle_tuning, tmp_path_factory.mktemp("tuned"))


def test_on_the_circle_the_report_gives_tracking_and_penalty_apart_as_measured_per_run(
    circle_tuning, circle_outputs
):
    result = circle_tuning
    assert result.baseline.gains == PAPER
    assert result.wheel_limit == 20.0  # paper-circle sets no limit: the documented default
    poses = family_poses(CIRCLE, result.options)
    tuned = _family(CIRCLE, result.tuned.gains, poses, 20.0)
    paper = _family(CIRCLE, PAPER, poses, 20.0)
    # the tuned gains stay within the limit on every start; the paper's gains reach it
    assert all(m.saturation_time == 0.0 and m.peak_wheel <= 20.0 for m in tuned)
    assert max(m.saturation_time for m in paper) > 0.0
    assert result.tuned.within_limit and not result.baseline.within_limit
    # the tracking cost alone, measured here, is what the report gives, and the penalty the rest
    tracking_tuned = np.mean([m.tracking for m in tuned])
    tracking_paper = np.mean([m.tracking for m in paper])
    assert result.tuned.tracking_cost == pytest.approx(tracking_tuned, rel=1e-9)
    assert result.baseline.tracking_cost == pytest.approx(tracking_paper, rel=1e-9)
    assert result.baseline.penalty == pytest.approx(result.baseline.cost - tracking_paper, rel=1e-9)
    assert result.tuned.settling == tuned[0].settling and result.baseline.settling == paper[0].settling
    # the report says which got better and which worse, as measured here
    report = circle_outputs["report"].read_text()
    lines = _verdict_lines(report)
    for measure, tuned_value, paper_value in (
        ("tracking cost", tracking_tuned, tracking_paper),
        ("settling of the nominal run", tuned[0].settling, paper[0].settling),
        ("worst settling over the family", max(m.settling for m in tuned), max(m.settling for m in paper)),
        ("longest saturation", 0.0, max(m.saturation_time for m in paper)),
    ):
        assert tuned_value != paper_value, measure
        assert measure in lines["Improved" if tuned_value < paper_value else "Worse"], measure
    worse = tracking_tuned > tracking_paper
    assert f"The tuned gains track {'worse' if worse else 'better'}" in report
    relative = 100.0 * abs(tracking_tuned / tracking_paper - 1.0)
    assert (
        f"{tracking_paper:.4f} -> {tracking_tuned:.4f} ({relative:.1f} % {'higher' if worse else 'lower'})"
        in report
    )
    assert f"| {result.baseline.tracking_cost:.4f} | {result.baseline.penalty:.4f} |" in report


@pytest.mark.slow
def test_on_the_laggy_circle_the_tuned_gains_track_where_the_papers_diverge():
    options = TuningOptions(budget=64, family_size=4, seed=0)
    result = tune(LAGGY, options)
    own = float(LAGGY.tracker["wheel_speed_max"])
    assert own == 0.0  # the scenario's tracker has no limit
    poses = family_poses(LAGGY, options)
    held_out = family_poses(LAGGY, dataclasses.replace(options, seed=99))[1:]  # starts the search never saw
    # the paper's gains: without a limit the loop blows up; with the tuning's 20 rad/s they saturate
    assert math.isinf(_measure(LAGGY, PAPER, poses[0], own).tracking)
    paper = _family(LAGGY, PAPER, poses, 20.0)
    assert all(m.saturation_time > 5.0 and math.isinf(m.settling) for m in paper)
    # the tuned gains, with the tuning's limit and without one, on the family and on new starts
    starts = np.concatenate([poses, held_out])
    limited, unlimited = (_family(LAGGY, result.tuned.gains, starts, limit) for limit in (20.0, own))
    for m in limited + unlimited:
        assert m.saturation_time == 0.0 and math.isfinite(m.settling) and m.final_error < 0.005
    tuned = limited[: len(poses)]
    tracking_tuned = np.mean([m.tracking for m in tuned])
    tracking_paper = np.mean([m.tracking for m in paper])
    assert tracking_tuned < 0.1 * tracking_paper  # on the tracking cost alone, the penalty left out
    assert result.tuned.tracking_cost == pytest.approx(tracking_tuned, rel=1e-9)
    assert result.baseline.diverged_without_limit > 0 and result.tuned.diverged_without_limit == 0
    measured = {c.measure.split(" (")[0]: c for c in changes(result)}
    assert measured["tracking cost"].verdict == "improved"
    assert measured["diverged runs with the scenario's own tracker limit"].verdict == "improved"


@pytest.mark.slow
def test_tuned_scenario_file_is_a_complete_scenario_that_simulate_takes(
    circle_tuning, circle_outputs, tmp_path
):
    paths = circle_outputs
    assert paths["toml"].name == "paper-circle-tuned.toml"
    png = paths["plot"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert (int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")) == (1100, 800)  # 11 x 8 in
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
    route = dataclasses.replace(route, title='a "quoted" title\\ with θ', paper_claim="line one\nline two")
    text = scenario_toml(route, "a comment\non two lines")
    assert text.startswith("# a comment\n# on two lines\n")
    assert tomllib.loads(text)["title"] == route.title
    path = tmp_path / "route.toml"
    path.write_text(text, encoding="utf-8")
    loaded = load_scenario(path)
    for section in ("reference", "tracker", "plant"):
        assert dict(getattr(loaded, section)) == dict(getattr(route, section))
    assert (loaded.stop_time, loaded.step) == (route.stop_time, route.step)
    assert (loaded.title, loaded.paper_claim) == (route.title, route.paper_claim)
    assert isinstance(tomllib.loads(text)["plant"]["noise_seed"], int)


@pytest.mark.slow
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


@pytest.mark.slow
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
    tracking = tracking_costs(result, options)
    assert tracking[0] == pytest.approx(expected - 7.0 * result.saturation_time[0] - 3.0, rel=1e-12)
    assert math.isinf(tracking[1])  # a diverged run has no tracking cost


def test_tuning_options_are_checked():
    with pytest.raises(ValueError, match="budget"):
        TuningOptions(budget=0)
    with pytest.raises(ValueError, match="wheel_limit"):
        TuningOptions(wheel_limit=-1.0)
    assert dataclasses.replace(TuningOptions(), wheel_limit=5.0).limit_for(CIRCLE) == 5.0


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [
        (["tune", "no-such-scenario", "--serial"], "no scenario"),
        (["tune", "paper-circle", "--budget", "0", "--serial"], "budget"),
        (["tune", "paper-circle", "--position-spread", "-1", "--serial"], "--position-spread must be"),
        (["tune", "paper-circle", "--scheduler", "127.0.0.1:1"], "tcp://HOST:PORT"),
        (["tune", "paper-circle", "--scheduler", "tcp://127.0.0.1:1", "--budget", "4"], "cannot reach"),
    ],
)
def test_bad_tune_input_is_one_readable_line(args, message, tmp_path):
    done = CliRunner().invoke(app, [*args, "--out", str(tmp_path)])
    assert done.exit_code == 1
    assert message in done.output
    assert "Traceback" not in done.output


@pytest.mark.slow
def test_tune_command_writes_the_three_files(tmp_path):
    done = CliRunner().invoke(
        app,
        ["tune", "paper-circle", "--budget", "32", "--family-size", "3", "--serial", "--out", str(tmp_path),
         "--position-spread", "0.3", "--heading-spread", "0.4"],
    )  # fmt: skip
    assert done.exit_code == 0, done.output
    for name in ("paper-circle-tuned.toml", "paper-circle-tuning.md", "paper-circle-tuning.png"):
        assert (tmp_path / name).is_file(), name
    assert "% lower" in done.output
    # the family's start spread is the one asked for (kills: --position-spread not passed on)
    report = (tmp_path / "paper-circle-tuning.md").read_text(encoding="utf-8")
    assert "0.3 m in x and y and 0.4 rad in theta" in report


# -- a measured vehicle as it may differ from its file; the gateway's pinned-commands stop --------


def _measured_vehicle_scenario(**response):
    from agvfmu.core import Response

    values = {
        "speed_dead_time": 0.13, "speed_lag": 0.18, "accel_max": 0.9, "speed_trim_time": 3.6,
        "yaw_accel_max": 2.1, "yaw_rate_max": 2.094, "internal_step": 0.01,
    }  # fmt: skip
    vehicle = Response(**{**values, **response})
    return dataclasses.replace(load_scenario("warehouse-route"), response=vehicle, predict=True)


def test_a_measured_vehicle_is_tuned_over_how_it_may_differ_with_the_measured_model():
    # kills: the mismatch members not made, their model taken as their own response (then a
    # heading offset is predicted away and a speed factor mapped away), the option ignored
    from agvfmu.tools.tuning.search import MISMATCH, family_members, member_models, simulate_family

    scenario = _measured_vehicle_scenario()
    options = TuningOptions(family_size=1, stop_time=12.0)
    members = family_members(scenario, options)
    assert len(members) == 1 + len(MISMATCH)
    assert [m.speed_gain for _, m in members[1:3]] == [1.05, 0.95]
    assert [m.heading_offset for _, m in members[3:]] == [0.03, -0.03]
    assert set(member_models(scenario, options)) == {scenario.response}
    assert len(family_members(scenario, dataclasses.replace(options, mismatch=False))) == 1
    assert len(family_members(dataclasses.replace(scenario, predict=False), options)) == 1
    gains = np.tile([0.5, 1.0, 4.0, 3.0], (len(members), 1))
    start = np.tile([scenario.plant[k] for k in ("x0", "y0", "theta0")], (len(members), 1))
    responses = [r for _, r in members]
    told = simulate_family(scenario, gains, start, options, keep_trajectories=True, responses=responses,
                           models=member_models(scenario, options))  # fmt: skip
    known = simulate_family(scenario, gains, start, options, keep_trajectories=True, responses=responses)
    # the vehicle as measured runs alike; a speed factor the tracker does not know is not mapped
    # away (a heading offset no tracker knows), and every variant runs other than the vehicle
    assert told.trajectories is not None and known.trajectories is not None
    assert np.array_equal(told.trajectories[0], known.trajectories[0])
    for i in (1, 2):
        assert np.max(np.abs(told.trajectories[i] - known.trajectories[i])) > 1e-3, members[i][0]
    for i in range(1, len(members)):
        assert np.max(np.abs(told.trajectories[i][:, 6:9] - told.trajectories[0][:, 6:9])) > 1e-3


def test_commands_held_at_the_vehicles_cap_past_the_pinned_time_cost_a_divergence():
    # kills: the batch not scaling to the caps (nothing pinned), run_costs ignoring pinned_time
    from agvfmu.tools.tuning.search import run_costs, simulate_family, stopped

    scenario = _measured_vehicle_scenario(yaw_rate_max=0.3)  # the route's 1 m arcs need 0.5 rad/s
    options = TuningOptions(family_size=1, stop_time=20.0, mismatch=False)
    start = np.array([[scenario.plant[k] for k in ("x0", "y0", "theta0")]])
    result = simulate_family(scenario, np.array([[0.5, 1.0, 4.0, 3.0]]), start, options)
    assert result.pinned_time[0] > 1.0 and stopped(result, options)[0]
    assert run_costs(result, options)[0] == options.diverged_cost
    relaxed = dataclasses.replace(options, pinned_time=math.inf)
    assert not stopped(result, relaxed)[0] and run_costs(result, relaxed)[0] < options.diverged_cost
