"""One loop, three engines: through the pythonfmu FMUs, through the native FMUs and in-process, every
shipped scenario with every shipped vehicle file (and none) gives the same run, or the FMU loops
refuse it, before any work, naming what AGVPlant cannot hold of the vehicle's response; a
response AGVPlant does hold runs through the FMUs as in-process, prediction and all.

(The FMU loop used to run such a response on AGVPlant's nearest wheel model while the tracker
predicted and mapped for the response itself: on the paper circle with skid-steer-s8 the law
asked for 22,952 m/s and the run ended 57 m off, where the in-process loop settles in 4.8 s.)
"""

import subprocess
import sys

import numpy as np
import pytest

from agvfmu.core import Response
from agvfmu.errors import ScenarioError
from agvfmu.sim.cosim import cosimulate, wheel_model_gaps
from agvfmu.sim.scenarios import load_scenario, shipped_scenarios, shipped_vehicles
from agvfmu.sim.simulation import simulate
from agvfmu.sim.vehiclefile import VehicleFile, load_vehicle, write_vehicle

pytestmark = [pytest.mark.build, pytest.mark.slow]


@pytest.fixture(scope="module")
def engines(fmu_dir, native_dir):
    from agvfmu.fmi.native.build import NATIVE_MODELS, fmu_file

    return {
        "pythonfmu": {name: fmu_dir / f"{name}.fmu" for name in NATIVE_MODELS},
        "native": {name: native_dir / fmu_file(native, "2.0") for name, native in NATIVE_MODELS.items()},
    }


def _with_vehicle(name, vehicle):
    scenario = load_scenario(name)
    if vehicle is None:
        return scenario, None
    return scenario.with_vehicle(load_vehicle(shipped_vehicles()[vehicle]), vehicle), True  # as --vehicle


def _same_run(through, alone):
    assert through.diverged_at == alone.diverged_at
    assert through.data.shape == alone.data.shape
    scale = 1.0 + np.abs(alone.data)  # relative where a diverging run's numbers grow large
    assert np.max(np.abs(through.data - alone.data) / scale) < 1e-9


def test_every_shipped_scenario_and_vehicle_is_in_the_table():
    assert {"paper-circle", "paper-linear", "straight-line", "warehouse-route", "laggy-circle"} <= set(
        shipped_scenarios()
    )
    assert "skid-steer-s8" in shipped_vehicles()


@pytest.mark.parametrize("vehicle", [None, *shipped_vehicles()], ids=lambda v: v or "no-vehicle")
@pytest.mark.parametrize("name", list(shipped_scenarios()))
def test_the_fmu_loops_and_the_in_process_loop_agree_or_the_fmus_refuse(engines, name, vehicle):
    scenario, predict = _with_vehicle(name, vehicle)
    alone = simulate(scenario, predict=predict)
    gaps = wheel_model_gaps(scenario.response) if scenario.response is not None else []
    for engine, fmus in engines.items():
        if gaps:
            with pytest.raises(ScenarioError, match="the FMU loop cannot run") as refused:
                cosimulate(scenario, fmus=fmus, predict=predict)
            assert all(gap in str(refused.value) for gap in gaps), engine
            assert "--in-process" in str(refused.value)
        else:
            _same_run(cosimulate(scenario, fmus=fmus, predict=predict), alone)
    if gaps:  # the refusal is right: AGVPlant's nearest wheel model is another loop
        nearest = cosimulate(scenario, fmus=engines["pythonfmu"], predict=predict, nearest_wheel_model=True)
        rows = min(len(nearest.data), len(alone.data))
        assert nearest.diverged_at != alone.diverged_at or (
            np.max(np.abs(nearest.data[:rows] - alone.data[:rows])) > 1e-3
        )


@pytest.mark.parametrize("predict", [False, True])
def test_a_response_agvplant_holds_runs_through_the_fmus_as_in_process(engines, tmp_path, predict):
    # one dead time and one lag on both channels: AGVPlant's own wheel model, exactly
    response = Response(speed_dead_time=0.05, yaw_dead_time=0.05, speed_lag=0.05, yaw_lag=0.05)
    assert wheel_model_gaps(response) == []
    path = write_vehicle(tmp_path / "held.toml", VehicleFile.from_response(response))
    scenario = load_scenario("warehouse-route").replace(tracker={"k3": 10.0})
    scenario = scenario.with_vehicle(load_vehicle(path), str(path))
    alone = simulate(scenario, predict=predict)
    assert alone.diverged_at is None
    for fmus in engines.values():
        through = cosimulate(scenario, fmus=fmus, predict=predict)
        assert len(through.notes) == 1 and "exactly" in through.notes[0]
        _same_run(through, alone)
    # and the response is not the scenario's own wheel plant: the file changed the loop
    assert np.max(np.abs(simulate(load_scenario("warehouse-route").replace(tracker={"k3": 10.0})).data
                         - alone.data)) > 1e-3  # fmt: skip


def test_what_agvplant_cannot_hold_is_named():
    skid = load_vehicle(shipped_vehicles()["skid-steer-s8"]).response
    gaps = " ".join(wheel_model_gaps(skid))
    assert "two dead times (speed 0.25 s, yaw 0.1 s)" in gaps and "two lags" in gaps
    assert "acceleration limit" in gaps
    car = Response(yaw_full_speed=1.0, speed_gain=0.9, pose_delay=0.05)
    assert len(wheel_model_gaps(car)) == 3


def test_simulate_with_the_shipped_vehicle_refuses_the_fmu_loop_and_runs_in_process(fmu_dir, tmp_path):
    agvfmu = [sys.executable, "-m", "agvfmu", "simulate", "paper-circle", "--vehicle", "skid-steer-s8"]
    done = subprocess.run([*agvfmu, "--fmu-dir", str(fmu_dir), "--out", "o"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1 and len(lines) == 1, done.stdout + done.stderr
    assert "the FMU loop cannot run" in lines[0] and "--in-process" in lines[0]
    assert not (tmp_path / "o" / "paper-circle.csv").exists()
    assert done.stdout.count("nearest wheel model") == 0
    done = subprocess.run([*agvfmu, "--in-process", "--no-plot", "--out", "o"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = np.loadtxt(tmp_path / "o" / "paper-circle.csv", delimiter=",", skiprows=1)
    after = rows[:, 0] >= 6.0
    assert np.max(np.hypot(rows[after, 9], rows[after, 10])) < 0.02  # settled (measured 4.8 s)
