"""Vehicle responses and the tracker's delay prediction in the in-process loop, the batch and the co-simulation."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from agvfmu.core import Response
from agvfmu.errors import ScenarioError
from agvfmu.mavlink.simrover import ACKERMANN, SKID_STEER
from agvfmu.sim.batch import BatchRuns, simulate_batch
from agvfmu.sim.cosim import cosimulate
from agvfmu.sim.rover import TrackerPrediction
from agvfmu.sim.scenarios import Scenario, load_scenario, scenario_from_dict
from agvfmu.sim.simulation import simulate
from agvfmu.sim.vehiclefile import VehicleFile, write_vehicle

SKID = Response(
    speed_dead_time=0.25, speed_lag=0.1, accel_max=1.0, yaw_dead_time=0.1, yaw_lag=0.03, pose_delay=0.05
)
CAR = Response(
    speed_dead_time=0.2, speed_lag=0.1, accel_max=1.0, yaw_dead_time=0.1, yaw_lag=0.1, speed_gain=0.9,
    yaw_full_speed=1.0, turn_radius_min=0.5,
)  # fmt: skip
GAINS = {"k1": 1.0, "k2": 1.0, "k3": 4.0, "k4": 2.0, "wheel_speed_max": 15.0}
CAR_05 = Response(
    speed_dead_time=0.25, speed_lag=0.1, accel_max=1.0, yaw_dead_time=0.1, yaw_lag=0.03, yaw_full_speed=1.0,
    turn_radius_min=0.5,
)  # fmt: skip
"""A car-like vehicle that can drive the paper circle's convergence (the simrover's earlier
ACKERMANN; SITL's car, the simrover's now, turns no tighter than 0.9 m, and the circle's 1 m from a
0.58 m start needs tighter)."""


def _scenario(name: str, response: Response | None, predict: bool, stop: float = 12.0):
    base = load_scenario(name).replace(tracker=GAINS, plant={"dead_time": 0.2, "wheel_lag": 0.1})
    return dataclasses.replace(base, response=response, predict=predict, stop_time=stop)


@pytest.mark.slow
@pytest.mark.parametrize("predict", [False, True])
def test_batch_equals_the_per_run_loop_with_responses_and_prediction(predict: bool) -> None:
    # kills: BatchRover.step without speed_gain; BatchPrediction.predict with lead 0 or the
    # motion reversed; the measured pose not pose_delay late
    scenarios = [
        _scenario("warehouse-route", SKID, predict),
        _scenario("warehouse-route", CAR, predict),
        dataclasses.replace(_scenario("paper-circle", SKID, predict), name="circle"),
    ]
    batch = simulate_batch(BatchRuns.from_scenarios(scenarios), 0.01, 12.0, keep_trajectories=True)
    assert batch.trajectories is not None
    for i, scenario in enumerate(scenarios):
        alone = simulate(scenario)
        assert alone.diverged_at is None
        assert np.max(np.abs(batch.trajectories[i] - alone.data)) < 1e-9


@pytest.mark.slow
def test_batch_maps_car_like_commands_as_the_per_run_loop() -> None:
    # kills: BatchPrediction.applied not mapping, mapping at the law's speed instead of the lead
    # model's, mapping the runs that do not predict, the reference speed not passed
    car = dataclasses.replace(CAR, speed_gain=1.0, yaw_dead_time=0.2)  # aligned: only the mapping sends
    batches = (
        [_scenario("warehouse-route", car, True), _scenario("warehouse-route", car, False)],
        [
            dataclasses.replace(_scenario("paper-circle", ACKERMANN, True), name="circle"),
            dataclasses.replace(_scenario("paper-circle", ACKERMANN, False), name="circle, unknown"),
            _scenario("warehouse-route", car, True),  # in a batch whose other runs hold a channel
        ],
    )
    for scenarios in batches:
        batch = simulate_batch(BatchRuns.from_scenarios(scenarios), 0.01, 12.0, keep_trajectories=True)
        assert batch.trajectories is not None
        for i, scenario in enumerate(scenarios):
            alone = simulate(scenario)
            assert alone.diverged_at is None
            assert np.max(np.abs(batch.trajectories[i] - alone.data)) < 1e-9


def _true_error_after(scenario, run, after: float) -> float:
    """The largest distance (m) from the vehicle's pose to the reference at the same instant, after ``after`` s."""
    reference = scenario.make_reference()
    times = run["time"]
    x, y = np.array([reference.sample(float(t))[:2] for t in times]).T
    late = times >= after
    return float(np.max(np.hypot(run["x"] - x, run["y"] - y)[late]))


@dataclasses.dataclass(frozen=True)
class _KnowsTheSkidSteer(Scenario):
    """A tracker that predicts over the skid steer's channels but knows nothing of car-like steering."""

    def make_prediction(self) -> TrackerPrediction:
        return TrackerPrediction(SKID_STEER, self.tracker_vehicle(), self.plant["v0"], self.plant["omega0"])


def test_the_mapping_tracks_the_ackermann_rover_on_the_paper_circle() -> None:
    # kills: TrackerPrediction not mapping (0.39 m); the circle unmapped as the gateway without a
    # vehicle file runs it: 0.41 m (0.40 m through the gateway over loopback)
    gains = {"k1": 0.5, "k2": 1.0, "k3": 4.0, "k4": 3.0}
    scenario = dataclasses.replace(
        load_scenario("paper-circle").replace(tracker=gains), response=CAR_05, stop_time=20.0
    )
    assert CAR_05.pose_delay == 0.0  # the measured pose is the pose now
    mapped = _true_error_after(scenario, simulate(scenario, predict=True), 10.0)
    unknown = _true_error_after(scenario, simulate(scenario, predict=False), 10.0)
    skid = _KnowsTheSkidSteer(**{f.name: getattr(scenario, f.name) for f in dataclasses.fields(scenario)})
    unmapped = _true_error_after(skid, simulate(skid, predict=True), 10.0)
    assert mapped < 0.012  # measured 0.66 cm (1.2 cm through the gateway over loopback)
    assert unknown > 0.3 and unmapped > 0.3


def test_batch_prediction_over_the_wheel_plant_equals_the_per_run_loop() -> None:
    scenario = _scenario("paper-circle", None, True)
    batch = simulate_batch(BatchRuns.from_scenarios([scenario]), 0.01, 12.0, keep_trajectories=True)
    assert batch.trajectories is not None
    assert np.max(np.abs(batch.trajectories[0] - simulate(scenario).data)) < 1e-9


def test_prediction_changes_the_loop_and_reduces_the_error_of_the_s8_skid_steer() -> None:
    # kills: simulate ignoring predict (the two runs equal)
    errors = {}
    for predict in (False, True):
        run = simulate(_scenario("warehouse-route", dataclasses.replace(SKID, pose_delay=0.0), predict, 35.0))
        after = run["time"] >= 10.0
        errors[predict] = float(np.max(np.hypot(run["x_e"][after], run["y_e"][after])))
    assert errors[True] < 0.8 * errors[False]


def test_batch_refuses_a_pose_delay_off_the_grid() -> None:
    scenario = _scenario("paper-circle", dataclasses.replace(SKID, pose_delay=0.055), False)
    with pytest.raises(ValueError, match="pose_delay 0.055"):
        simulate_batch(BatchRuns.from_scenarios([scenario]), 0.01, 1.0)


def test_cosim_with_prediction_equals_the_in_process_loop(fmu_dir) -> None:
    # kills: the reference FMU not led by the lead (stepped at t), the predictor not fed
    scenario = _scenario("paper-circle", None, True, stop=6.0)
    fmus = {name: fmu_dir / f"{name}.fmu" for name in ("AGVReference", "AGVTracker", "AGVPlant")}
    co = cosimulate(scenario, fmus=fmus)
    alone = simulate(scenario)
    assert np.max(np.abs(co.data - alone.data)) < 1e-12
    assert np.max(np.abs(co.data - simulate(scenario, predict=False).data)) > 1e-3


def test_cosim_with_a_response_runs_the_nearest_wheel_model_and_says_so(fmu_dir) -> None:
    # kills: AGVPlant given the scenario's own wheel options instead of the response's nearest
    scenario = _scenario("paper-circle", SKID, False, stop=3.0)
    fmus = {name: fmu_dir / f"{name}.fmu" for name in ("AGVReference", "AGVTracker", "AGVPlant")}
    co = cosimulate(scenario, fmus=fmus, nearest_wheel_model=True)
    assert len(co.notes) == 1 and "nearest wheel model" in co.notes[0]
    options = SKID.plant_options(0.1)
    wheel = dataclasses.replace(
        scenario.replace(plant={"dead_time": options.dead_time, "wheel_lag": options.wheel_lag,
                                "wheel_accel_max": options.wheel_accel_max}),
        response=None,
    )  # fmt: skip
    assert np.max(np.abs(co.data - simulate(wheel).data)) < 1e-12


def test_a_scenario_includes_a_vehicle_file_and_its_own_keys_win(tmp_path) -> None:
    # kills: the vehicle path taken relative to the working folder; the file's keys winning
    (tmp_path / "vehicles").mkdir()
    write_vehicle(tmp_path / "vehicles" / "rover.toml", VehicleFile.from_response(SKID))
    (tmp_path / "s.toml").write_text(
        'name = "s"\nvehicle = "vehicles/rover.toml"\n[response]\nyaw_lag = 0.2\n'
        "[plant]\nwheel_lag = 0.5\n[tracker]\npredict = true\n",
        encoding="utf-8",
    )
    s = load_scenario(tmp_path / "s.toml")
    assert s.response == dataclasses.replace(SKID, yaw_lag=0.2)
    assert (s.plant["dead_time"], s.plant["wheel_lag"]) == (0.25, 0.5)
    assert s.predict and "predict" not in s.tracker
    both = scenario_from_dict(
        {"name": "b", "vehicle": {"file": "vehicles/rover.toml", "wheel_radius": 0.07}}, "b", tmp_path
    )
    assert both.response == SKID and both.tracker["wheel_radius"] == 0.07


@pytest.mark.parametrize(
    "data, message",
    [
        ({"name": "t", "vehicle": "nowhere.toml"}, "vehicle file not found"),
        ({"name": "t", "response": {"speed_lag": -1.0}}, "speed_lag"),
        ({"name": "t", "response": {"lag": 1.0}}, "no parameter 'lag'"),
        ({"name": "t", "tracker": {"predict": 1}}, "predict must be true or false"),
        ({"name": "t", "family": [{"name": "a", "yaw_lag": "x"}]}, "yaw_lag must be a number"),
    ],
)
def test_bad_vehicle_parts_are_refused(data, message, tmp_path) -> None:
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data, "t", tmp_path)


def test_the_field_family_parses() -> None:
    s = load_scenario("models/tuning/field-family.toml")
    assert len(s.family) >= 8
    names = {m.name: m.response for m in s.family}
    assert names["car-like"].car_like and names["car-like"].turn_radius_min == 0.5
    s8 = names["skid-steer-s8"]
    assert (s8.speed_dead_time, s8.speed_lag, s8.accel_max, s8.yaw_dead_time, s8.yaw_lag) == (
        0.25, 0.1, 1.0, 0.1, 0.03,
    )  # fmt: skip


def _cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "agvfmu", *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )


@pytest.mark.slow
def test_simulate_with_a_vehicle_file(tmp_path) -> None:
    # kills: --vehicle ignored (the run equals the scenario's own)
    vehicle = write_vehicle(tmp_path / "rover.toml", VehicleFile.from_response(SKID))
    runs = {}
    for flags in ((), ("--vehicle", str(vehicle)), ("--vehicle", str(vehicle), "--no-predict")):
        out = tmp_path / str(len(runs))
        done = _cli("simulate", "paper-circle", "--in-process", "--stop", "3", "--no-plot",
                    "--out", str(out), *flags, cwd=tmp_path)  # fmt: skip
        assert done.returncode == 0, done.stderr
        runs[flags] = np.loadtxt(out / "paper-circle.csv", delimiter=",", skiprows=1)
    plain, predicted, unpredicted = runs.values()
    assert np.max(np.abs(plain - predicted)) > 1e-3
    assert np.max(np.abs(predicted - unpredicted)) > 1e-4
    bad = tmp_path / "bad.toml"
    bad.write_text("[response]\nspeed_lag = -1\n", encoding="utf-8")
    for command in ("simulate", "tune"):
        done = _cli(command, "paper-circle", "--vehicle", str(bad), "--out", str(tmp_path), cwd=tmp_path)
        assert done.returncode == 1
        assert done.stderr.count("\n") == 1 and "speed_lag" in done.stderr and "Traceback" not in done.stderr
