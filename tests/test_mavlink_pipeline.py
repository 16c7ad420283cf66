"""The field workflow end to end: identify the vehicle, tune for it, drive it with prediction.

The simulated rover (DESIGN §8's skid steer: 0.25 s speed dead time, the yaw rate at 90 % in
0.17 s, 1 m/s^2; and the car-like frame of the same section, the README's tables: the simrover's
own frames are SITL's since issue 17, measured on SITL itself in test_sitl_gateway.py) is identified by ``agvfmu identify --arm`` and driven by
``agvfmu gateway --arm`` as the command line configures them, in simulated time
(:mod:`tests.helpers.simulated`: the real programs over in-memory MAVLink 2); ``agvfmu tune`` is
the command itself. With the identified vehicle file, gains tuned for it and the prediction on,
the warehouse route must stay below 5 cm after convergence (8.3 cm is what hand-tuned gains
alone gave) and the paper circle below 2 cm; the same runs without prediction are measured
beside them. The runs are deterministic: where the issue sets no bound, the bounds are the
figures measured in simulated time with a margin of about 20 % (the identification and the tuner
are numerical fits: a change of either moves them a little).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from agvfmu.mavlink.simrover import SimRoverOptions
from agvfmu.paths import models_dir
from agvfmu.sim.vehiclefile import load_vehicle
from agvfmu.tools.bench.field import CAR_S8 as ACKERMANN
from agvfmu.tools.bench.field import S8 as SKID_STEER
from agvfmu.tools.bench.field import true_errors
from tests.helpers.simulated import SimCase, SimOutcome, identify_vehicle, run_cases

BOUNDS = {"warehouse-route": 0.05, "paper-circle": 0.02}
# (duration, settle) s: the route's ramp brings it onto the path by 8 s; the circle starts 0.58 m and
# 30 degrees off and its tuned gains, kept clear of the speed limit, converge with a time constant
# of about 3 s (measured: 55 cm at 0 s, 6.5 cm at 8 s, 1.9 cm at 10 s, 0.8 cm at 14 s)
RUNS = {"paper-circle": (26.0, 14.0), "warehouse-route": (34.0, 8.0)}
ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)  # agvfmu simrover --vehicle skid-steer-s8


def _agvfmu(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agvfmu", *args], capture_output=True, text=True, timeout=timeout
    )


def _run(cases: list[SimCase], folder: Path) -> dict[tuple[str, str], SimOutcome]:
    """Run the cases, print their table, check each tracked to its end; by (trajectory, label)."""
    outcomes = run_cases(cases, folder)
    print("\n".join(f"{o.case.trajectory:16} {o.case.label:11} max {o.max_error * 100:5.2f} cm  "
                    f"rms {o.rms_error * 100:5.2f} cm  {o.reason}" for o in outcomes))  # fmt: skip
    for o in outcomes:
        assert o.error is None and o.fault is None, (o.case, o.error, o.fault)
        assert o.reason == f"tracked {o.case.duration:g} s" and o.left_in == "HOLD", o.reason
    return {(o.case.trajectory, o.case.label): o for o in outcomes}


@pytest.fixture(scope="module")
def identified(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pipeline") / "rover.toml"
    return identify_vehicle(ROVER, out).path


@pytest.fixture(scope="module")
def tuned(identified: Path) -> Path:
    folder = identified.parent / "tuned"
    scenario = models_dir() / "warehouse-route.toml"
    done = _agvfmu(
        "tune", str(scenario), "--also", "paper-circle", "--convergence-weight", "10", "--vehicle",
        str(identified), "--predict", "--budget", "96", "--family-size", "4", "--serial", "--out", str(folder),
        timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    (path,) = folder.glob("*-tuned.toml")
    return path


@pytest.mark.slow  # the fit: about 10 s
def test_identified_file_is_the_vehicle(identified: Path) -> None:
    r = load_vehicle(identified).response
    loop = 0.5 / ROVER.physics_rate  # a setpoint acts from the rover's next physics tick
    assert r.speed_dead_time == pytest.approx(SKID_STEER.speed_dead_time + loop, abs=0.01)
    assert r.yaw_dead_time == pytest.approx(SKID_STEER.yaw_dead_time + loop, abs=0.01)
    assert r.accel_max == pytest.approx(1.0, rel=0.03)
    assert r.speed_lag == pytest.approx(SKID_STEER.speed_lag, rel=0.1)
    assert r.yaw_lag == pytest.approx(SKID_STEER.yaw_lag, rel=0.1)


@pytest.mark.slow  # agvfmu tune --budget 96: about 100 s
def test_prediction_with_identified_vehicle_and_tuned_gains(identified: Path, tuned: Path, tmp_path) -> None:
    cases = [
        SimCase("skid (DESIGN §8)", trajectory, duration, settle, SKID_STEER, tuned, identified, predict,
                "predict" if predict else "no-predict")
        for trajectory, (duration, settle) in RUNS.items()
        for predict in (True, False)
    ]  # fmt: skip
    by = _run(cases, tmp_path)
    for trajectory, bound in BOUNDS.items():
        predicted, plain = by[(trajectory, "predict")], by[(trajectory, "no-predict")]
        assert predicted.max_error < bound, (trajectory, predicted.max_error)
        assert predicted.log["lead"][predicted.log["state"] == "tracking"].min() > 0.2  # it did predict
        assert (plain.log["lead"][plain.log["state"] == "tracking"] == 0.0).all()
    # on the route, where the dead time shows, the prediction is what makes the difference
    assert (
        by[("warehouse-route", "predict")].max_error < 0.3 * by[("warehouse-route", "no-predict")].max_error
    )
    # and the circle has converged by 10 s already (below 5 cm)
    when, error = true_errors(by[("paper-circle", "predict")].log)
    assert error[when > 10.0].max() < 0.05


@pytest.fixture(scope="module")
def identified_car(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pipeline-car") / "car.toml"
    return identify_vehicle(SimRoverOptions(ready_delay=0.5, response=ACKERMANN), out).path


@pytest.mark.slow  # the fit: about 10 s
def test_car_like_rover_with_identify_and_the_mapping(identified_car: Path, tmp_path) -> None:
    """ArduPilot's default (Ackermann) frame: identified, mapped, predicted; the default gains."""
    response = load_vehicle(identified_car).response
    assert response.car_like and response.yaw_full_speed == pytest.approx(1.0, rel=0.1)
    cases = [
        SimCase("ackermann", trajectory, duration, settle, ACKERMANN, None, vehicle, None, name)
        for trajectory, (duration, settle) in RUNS.items()
        for name, vehicle in (("identified", identified_car), ("unknown", None))
    ]
    by = _run(cases, tmp_path)
    # measured in simulated time with the default gains: route 1.02 cm, circle 2.12 cm (the default
    # gains converge slowly at 0.2 m/s); the vehicle unknown: 21.2 cm, 37.0 cm (over loopback, the
    # README: 0.9, 2.1, 21.2, 37.0 cm)
    assert by[("warehouse-route", "identified")].max_error < 0.0125
    assert by[("paper-circle", "identified")].max_error < 0.025
    for trajectory in RUNS:
        assert by[(trajectory, "identified")].max_error < 0.5 * by[(trajectory, "unknown")].max_error


@pytest.mark.slow
def test_a_turn_tighter_than_the_vehicle_can_drive_is_refused_before_connecting(tmp_path: Path) -> None:
    car = tmp_path / "car.toml"
    car.write_text("[response]\nturn_radius_min = 0.5\nyaw_full_speed = 1.0\n")
    done = _agvfmu(
        "gateway", "--connect", "tcp:127.0.0.1:9", "--trajectory", "arc v=0.3 radius=0.3", "--vehicle", str(car),
        timeout=60,
    )  # fmt: skip
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == (
        "error: the trajectory turns on a radius of 0.3 m, tighter than the vehicle's minimum turning radius "
        "of 0.5 m (its vehicle file): refused before engaging"
    )
    assert "Traceback" not in done.stderr
    # a radius it can drive goes on to connect (and fails there: nothing listens on port 9)
    done = _agvfmu(
        "gateway", "--connect", "tcp:127.0.0.1:9", "--trajectory", "arc v=0.3 radius=0.6", "--vehicle", str(car),
        "--connect-timeout", "1", timeout=60,
    )  # fmt: skip
    assert done.returncode == 1 and "refused before engaging" not in done.stderr
