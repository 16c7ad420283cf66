"""The field workflow end to end: identify the vehicle, tune for it, drive it with prediction.

All real: ``agvfmu simrover`` (DESIGN §8's skid steer: 0.25 s speed dead time, the yaw rate at
90 % in 0.17 s, 1 m/s^2) and ``agvfmu identify``, ``agvfmu tune`` and ``agvfmu gateway`` as a user
runs them, over loopback TCP. With the identified vehicle file, gains tuned for it and the
prediction on, the warehouse route must stay below 5 cm after convergence (8.3 cm is what hand-
tuned gains alone gave) and the paper circle below 2 cm; the same runs without prediction are
measured beside them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from agvfmu.paths import models_dir
from agvfmu.sim.vehiclefile import load_vehicle
from agvfmu.tools.bench.field import FieldCase, FieldOutcome, run_cases, start_rover, true_errors

BOUNDS = {"warehouse-route": 0.05, "paper-circle": 0.02}
# (duration, settle) s: the route's ramp brings it onto the path by 8 s; the circle starts 0.58 m and
# 30 degrees off and its tuned gains, kept clear of the speed limit, converge with a time constant
# of about 3 s (measured: 55 cm at 0 s, 6.5 cm at 8 s, 1.9 cm at 10 s, 0.8 cm at 14 s)
RUNS = {"paper-circle": (26.0, 14.0), "warehouse-route": (34.0, 8.0)}


def _agvfmu(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agvfmu", *args], capture_output=True, text=True, timeout=timeout
    )


def _run(cases: list[FieldCase]) -> dict[tuple[str, str], FieldOutcome]:
    """Run the cases (4 at a time), print their table, check each tracked to its end; by (trajectory, gains)."""
    outcomes = run_cases(cases, jobs=4)
    print("\n".join(f"{o.case.trajectory:16} {o.case.gains:11} max {o.max_error * 100:5.2f} cm  "
                    f"rms {o.rms_error * 100:5.2f} cm  {o.reason}" for o in outcomes))  # fmt: skip
    for o in outcomes:
        assert o.returncode == 0, o.stderr[-2000:]
    return {(o.case.trajectory, o.case.gains): o for o in outcomes}


@pytest.fixture(scope="module")
def identified(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("pipeline")
    out = folder / "rover.toml"
    with start_rover(()) as port:
        done = _agvfmu(
            "identify", "--connect", f"tcp:127.0.0.1:{port}", "--arm", "--out", str(out), timeout=120
        )
    assert done.returncode == 0, done.stdout + done.stderr
    return out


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


def test_identified_file_is_the_vehicle(identified: Path) -> None:
    r = load_vehicle(identified).response
    assert r.speed_dead_time == pytest.approx(0.25, abs=0.02)
    assert r.yaw_dead_time == pytest.approx(0.10, abs=0.02)
    assert r.accel_max == pytest.approx(1.0, rel=0.1)


def test_prediction_with_identified_vehicle_and_tuned_gains(identified: Path, tuned: Path) -> None:
    cases = [
        FieldCase("skid (DESIGN §8)", trajectory, duration, settle, (),
                  ("--vehicle", str(identified), "--gains", str(tuned), flag), flag.lstrip("-"))
        for trajectory, (duration, settle) in RUNS.items()
        for flag in ("--predict", "--no-predict")
    ]  # fmt: skip
    by = _run(cases)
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
    with start_rover(("--frame", "ackermann")) as port:
        done = _agvfmu(
            "identify", "--connect", f"tcp:127.0.0.1:{port}", "--arm", "--out", str(out), timeout=120
        )
    assert done.returncode == 0, done.stdout + done.stderr
    return out


def test_car_like_rover_with_identify_and_the_mapping(identified_car: Path) -> None:
    """ArduPilot's default (Ackermann) frame: identified, mapped, predicted; the default gains."""
    response = load_vehicle(identified_car).response
    assert response.car_like and response.yaw_full_speed == pytest.approx(1.0, rel=0.1)
    cases = [
        FieldCase("ackermann", trajectory, duration, settle, ("--frame", "ackermann"), gateway, name)
        for trajectory, (duration, settle) in RUNS.items()
        for name, gateway in (("identified", ("--vehicle", str(identified_car))), ("unknown", ()))
    ]
    by = _run(cases)
    # measured on this machine with the default gains: route 0.9 cm, circle 2.1 cm (the default
    # gains converge slowly at 0.2 m/s); the vehicle unknown: 21 cm, 38 cm
    assert by[("warehouse-route", "identified")].max_error < 0.05
    assert by[("paper-circle", "identified")].max_error < 0.08
    for trajectory in RUNS:
        assert by[(trajectory, "identified")].max_error < 0.5 * by[(trajectory, "unknown")].max_error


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
