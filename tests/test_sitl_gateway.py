"""The gateway on the real autopilot, ArduPilot Rover SITL, as a field user drives it (issue 17).

Real time (SITL at speed-up 1; the gateway is a companion computer's program), the commands as a
user types them (:func:`agvfmu.tools.bench.sitl.run_gateway`, ``run_identify``, ``tune_for``),
errors measured at each measured pose's own instant (the log's ``error_pose``). On both frames:
``identify`` (its figures), the default gains, and ``identify -> tune --vehicle -> gateway
--vehicle`` with prediction; on the car the shipped warehouse route is refused (its 0.8 m arc is
tighter than the turning radius identify finds) and the route it can drive is tracked without a
fault that is not one; one run with 200 ms of telemetry delay each way.

The bounds are what these runs measured on this machine (2-core VM, 2026-12-20) with a margin:
they are regressions bounds, not the issue's targets (the README states both). A run that SITL
fell behind real time in (a loaded machine: a pose older than 0.3 s, tracking paused) is driven
once more, as the bench does.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from agvfmu.mavlink.link import Link
from agvfmu.sim.vehiclefile import load_vehicle
from agvfmu.tools.bench.sitl import (
    CAR_ROUTE,
    CIRCLE,
    ROUTE,
    GatewayRun,
    Sitl,
    read_params,
    run_gateway,
    run_identify,
    sitl_vehicle,
    tune_for,
)
from tests.helpers.sitl import relay_thread

pytestmark = [pytest.mark.sitl, pytest.mark.realtime, pytest.mark.slow]

TUNE_BUDGET = 48  # agvfmu tune's budget: about 3 min serial here


@dataclasses.dataclass(frozen=True)
class Field:
    sitl: Sitl
    folder: Path
    identified: Path


def _field(tmp_path_factory, model: str):
    folder = tmp_path_factory.mktemp(f"sitl-{model}")
    with sitl_vehicle(folder / "sitl", model=model) as vehicle:
        out = folder / f"{model}.toml"
        done = run_identify(vehicle, out)
        assert done.returncode == 0, done.stderr[-2000:]
        yield Field(vehicle, folder, out)


@pytest.fixture(scope="module")
def skid(tmp_path_factory):
    yield from _field(tmp_path_factory, "rover-skid")


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    yield from _field(tmp_path_factory, "rover")


@pytest.fixture(scope="module")
def skid_tuned(skid: Field) -> Path:
    return tune_for(skid.identified, ROUTE, skid.folder, TUNE_BUDGET)


def _drive(
    field: Field, trajectory: str, duration: float, settle: float, name: str, *options: str
) -> GatewayRun:
    for attempt in range(2):
        log = field.folder / f"{name}-{attempt}.csv"
        run = run_gateway(field.sitl, trajectory, duration, settle, log, options)
        if not run.disturbed:
            break
    print(f"{field.sitl.model} {trajectory[:30]} {name}: max {100 * run.max_error:.2f} cm, "
          f"rms {100 * run.rms_error:.2f} cm, {run.reason or run.returncode}")  # fmt: skip
    return run


def _tracked(run: GatewayRun, duration: float) -> None:
    assert run.returncode == 0 and run.reason.startswith(f"tracked {duration:g} s"), (
        run.reason,
        run.stderr[-1500:],
    )
    assert run.rows > 100


# -- identify ---------------------------------------------------------------------------------


def test_identify_finds_the_skid_steers_yaw_ramp_and_steady_gains(skid: Field) -> None:
    # the issue: no acceleration limit fitted (0.73 s "lag", yaw gain 1.48), the speed gain 1.07
    vehicle = load_vehicle(skid.identified)
    r = vehicle.response
    assert vehicle.fit["car_like"] is False and r.turn_radius_min == 0.0
    assert 1.7 < r.yaw_accel_max < 2.6  # ATC_STR_ACC_MAX 120 deg/s^2 = 2.09 rad/s^2
    assert r.yaw_lag < 0.15 and r.yaw_dead_time < 0.1
    assert r.yaw_gain == pytest.approx(1.0, abs=0.08) and r.speed_gain == pytest.approx(1.0, abs=0.06)
    assert 0.5 < r.accel_max < 1.5  # ATC_ACCEL_MAX 1 m/s^2
    with Link(skid.sitl.url1, 245, 190) as link:  # what the vehicle itself says, asked beside identify
        caps = read_params(link, ("WP_SPEED", "ATC_STR_RAT_MAX"))
    # the vehicle's own caps, not identify's --speed 0.5 / --yaw-rate 1
    assert r.yaw_rate_max == pytest.approx(math.radians(caps["ATC_STR_RAT_MAX"]), rel=1e-6)
    assert r.speed_max == pytest.approx(caps["WP_SPEED"], rel=1e-6) and r.speed_max > 0.5


def test_identify_finds_the_cars_turning_radius_and_its_yaw_delivery(car: Field) -> None:
    vehicle = load_vehicle(car.identified)
    r = vehicle.response
    assert vehicle.fit["car_like"] is True
    assert 0.8 < r.turn_radius_min < 1.05  # SITL's car: a 1.8 m turning circle
    assert r.yaw_full_speed == pytest.approx(1.0, abs=0.15)  # the yaw rate delivered ~ speed below 1 m/s
    assert 1.7 < r.yaw_accel_max < 2.6


def test_the_shipped_route_is_refused_on_the_car_before_it_moves(car: Field) -> None:
    run = run_gateway(
        car.sitl, ROUTE, 30.0, 8.0, car.folder / "refused.csv", ("--vehicle", str(car.identified))
    )
    assert run.returncode == 1 and run.rows == 0
    assert "tighter than the vehicle's minimum turning radius" in run.stderr, run.stderr[-1000:]
    assert "radius of 0.8 m" in run.stderr


# -- the skid steer ---------------------------------------------------------------------------


def test_default_gains_track_the_route_on_the_skid_steer(skid: Field) -> None:
    run = _drive(skid, ROUTE, 34.0, 8.0, "route-default")
    _tracked(run, 34.0)
    assert run.max_error < 0.11  # measured 6.9-8.6 cm (the issue: 6.7-8.6)


def test_identify_tune_and_prediction_track_the_route_and_the_circle(skid: Field, skid_tuned: Path) -> None:
    options = ("--vehicle", str(skid.identified), "--gains", str(skid_tuned))
    route = _drive(skid, ROUTE, 34.0, 8.0, "route-tuned", *options)
    _tracked(route, 34.0)
    # measured 4.6 cm with this budget, the speed bias learnt and the limit on the setpoint (5.7 cm
    # before the limit, 5.1-6.8 cm before the bias); the target, 3 cm, is not met: the peaks
    # are at the arcs' exits, where the turn rate ramps down at ATC_STR_ACC_MAX over 0.3 s and the
    # tuned gains' heading terms are weak (k3 2.8, k4 1.9); the final stop is 2.8 cm
    assert route.max_error < 0.08
    circle = _drive(skid, CIRCLE, 26.0, 15.0, "circle-tuned", *options)
    _tracked(circle, 26.0)  # the issue: stopped after 2 s on "commands pinned at their limits"
    assert (
        circle.max_error < 0.03
    )  # measured 1.17 cm (0.84 before the setpoint limit, 3.0-3.4 before the bias)


def test_a_200_ms_telemetry_delay_each_way_is_tracked_without_a_fault(skid: Field, skid_tuned: Path) -> None:
    def late(msg, now):
        return [(0.2, bytes(msg.get_msgbuf()))]

    with relay_thread(skid.sitl.port0, late, uplink_delay=0.2) as relay:
        through = dataclasses.replace(skid.sitl, port0=relay.port)
        options = ("--vehicle", str(skid.identified), "--gains", str(skid_tuned))
        run = run_gateway(through, ROUTE, 34.0, 8.0, skid.folder / "route-delayed.csv", options)  # one client
    print(f"route, 200 ms each way: max {100 * run.max_error:.2f} cm, rms {100 * run.rms_error:.2f} cm")
    _tracked(run, 34.0)
    # measured 6.5 cm (9.3 cm before the limit on the setpoint, its peak then in the final stop; 6.7
    # cm before the speed bias): the gateway measures what the link adds (TIMESYNC) and predicts over
    # it each way (31.5 cm when it predicted over the vehicle file's delays only)
    assert run.max_error < 0.12


# -- the car ----------------------------------------------------------------------------------


def test_the_car_tracks_the_route_it_can_drive_with_identify_and_prediction(car: Field) -> None:
    run = _drive(car, CAR_ROUTE, 30.0, 8.0, "car-route-identified", "--vehicle", str(car.identified))
    _tracked(run, 30.0)  # no stop on "commands pinned" at the car's steering limit
    # the bound; measured 6.5 cm, rms 5.5 (3.6 cm before the limit on the setpoint, 5.0 before
    # the speed bias): identify now fits the car's speed gain at 0.943 while its ATC_SPEED_I settles the
    # reported speed at the speed asked, so the law runs 2.3 cm/s short, 5 cm behind
    assert run.max_error < 0.10


def test_the_car_tracks_its_route_with_the_default_gains_without_a_false_fault(car: Field) -> None:
    run = _drive(car, CAR_ROUTE, 30.0, 8.0, "car-route-default")
    _tracked(run, 30.0)
    assert run.max_error < 0.35  # measured 17.9-19.7 cm (defaults know nothing of the car)
