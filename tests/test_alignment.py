"""The simulators' delay prediction holds the quicker channel back as the gateway does (channel alignment).

The gateway (:class:`agvfmu.mavlink.compensate.Compensator`) and the simulators
(:class:`agvfmu.sim.rover.TrackerPrediction`, the batch's twin, the co-simulation master) must
run the same predicted loop, so that ``agvfmu tune --vehicle`` tunes what the gateway runs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agvfmu.core import DiffDrivePlant, PlantOptions, ReferenceSample, Response, Vehicle
from agvfmu.core.kinematics import body_velocity, wheel_speeds
from agvfmu.mavlink.compensate import Compensator
from agvfmu.mavlink.frames import Pose
from agvfmu.sim.batch import BatchRuns, simulate_batch
from agvfmu.sim.cosim import cosimulate
from agvfmu.sim.rover import RoverPlant, TrackerPrediction
from agvfmu.sim.scenarios import Scenario, load_scenario
from agvfmu.sim.simulation import simulate

SKID = Response(
    speed_dead_time=0.25, speed_lag=0.1, accel_max=1.0, yaw_dead_time=0.1, yaw_lag=0.03, pose_delay=0.05
)
YAW_SLOWER = Response(speed_dead_time=0.1, speed_lag=0.05, yaw_dead_time=0.3, yaw_lag=0.1, pose_delay=0.02)
CAR_LIKE = dataclasses.replace(SKID, yaw_full_speed=1.0, turn_radius_min=0.5)
UNDER_DELIVERING = dataclasses.replace(SKID, speed_gain=0.9, yaw_gain=0.8)
VEHICLE = Vehicle(wheel_radius=0.1, track_width=0.5)
GAINS = {"k1": 1.0, "k2": 1.0, "k3": 4.0, "k4": 2.0, "wheel_speed_max": 15.0}


def _commands(k: int) -> tuple[float, float]:
    """A command sequence that changes every step: m/s, rad/s."""
    return 0.4 + 0.3 * math.sin(0.11 * k), 0.5 * math.cos(0.07 * k) + 0.2 * math.sin(0.5 * k)


@pytest.mark.parametrize("response", [SKID, YAW_SLOWER], ids=["speed-slower", "yaw-slower"])
def test_the_simulators_prediction_is_the_gateways_compensator(response: Response) -> None:
    # kills: TrackerPrediction's predictor over the response itself (not the aligned one), and
    # TrackerPrediction.applied returning the tracker's wheel speeds unaligned
    rng = np.random.default_rng(3)
    h, t0, v0, omega0 = 0.02, 5.0, 0.2, -0.1
    gateway = Compensator(response, predict=True)
    gateway.start(t0, v0, omega0)
    simulator = TrackerPrediction(response, VEHICLE, v0, omega0, t0)
    assert gateway.lead == simulator.lead == max(response.speed_dead_time, response.yaw_dead_time)
    worst_pose = worst_command = 0.0
    held = 0
    for k in range(300):
        t = t0 + k * h
        measured = tuple(rng.uniform(-2.0, 2.0, 3))
        seen = gateway.law_input(Pose(*measured), t, t).pose
        predicted = simulator.predict(measured, t)
        worst_pose = max(worst_pose, *(abs(a - b) for a, b in zip(seen, predicted, strict=True)))
        v, omega = _commands(k)
        reference = ReferenceSample(0.0, 0.0, 0.0, v, 0.0, 0.3 * math.sin(k / 9), -0.2 * math.cos(k / 7))
        sent = gateway.sent(t, *gateway.map(v, omega, t, reference, 0.0))
        sent_sim = body_velocity(*simulator.applied(t, *wheel_speeds(v, omega, VEHICLE), reference), VEHICLE)
        worst_command = max(worst_command, *(abs(a - b) for a, b in zip(sent, sent_sim, strict=True)))
        held += abs(sent[0] - v) + abs(sent[1] - omega) > 1e-6
    assert worst_pose < 1e-9 and worst_command < 1e-9
    assert held > 250  # the quicker channel really was held back


@pytest.mark.parametrize("response", [CAR_LIKE, UNDER_DELIVERING], ids=["car-like", "gains-0.9-0.8"])
def test_the_simulators_map_commands_as_the_gateway_does(response: Response) -> None:
    # kills: TrackerPrediction.applied not mapping; mapping at the law's own speed instead of
    # the predictor's; the predictor fed the unmapped command; the reference speed ignored
    rng = np.random.default_rng(4)
    h, t0, v0, omega0, v_ref = 0.02, 5.0, 0.2, -0.1, 0.5
    gateway = Compensator(response, predict=True)
    gateway.start(t0, v0, omega0)
    simulator = TrackerPrediction(response, VEHICLE, v0, omega0, t0)
    worst_pose = worst_command = 0.0
    speed_changed = 0
    for k in range(300):
        t = t0 + k * h
        measured = tuple(rng.uniform(-2.0, 2.0, 3))
        seen = gateway.law_input(Pose(*measured), t, t).pose
        predicted = simulator.predict(measured, t)
        worst_pose = max(worst_pose, *(abs(a - b) for a, b in zip(seen, predicted, strict=True)))
        v, omega = _commands(k)
        reference = ReferenceSample(0.0, 0.0, 0.0, v_ref, 0.0, 0.3 * math.sin(k / 9), -0.2 * math.cos(k / 7))
        sent = gateway.sent(t, *gateway.map(v, omega, t, reference, 0.0))
        sent_sim = body_velocity(*simulator.applied(t, *wheel_speeds(v, omega, VEHICLE), reference), VEHICLE)
        worst_command = max(worst_command, *(abs(a - b) for a, b in zip(sent, sent_sim, strict=True)))
        speed_changed += abs(sent[0] - v) > 1e-3  # the speed channel is not held: this is the mapping
    assert worst_pose < 1e-9 and worst_command < 1e-9
    assert speed_changed > (290 if response.speed_gain != 1.0 else 50)


def test_the_in_process_prediction_is_exact_on_its_model_at_the_slower_dead_time() -> None:
    # kills: the plant sent the tracker's wheel speeds instead of the aligned ones; the
    # predictor's lead the shorter dead time
    h = 0.01
    plant = RoverPlant(0.0, 0.0, 0.0, VEHICLE, PlantOptions(), SKID)
    prediction = TrackerPrediction(SKID, VEHICLE)
    steps_ahead = round(prediction.lead / h)
    predicted: dict[int, tuple[float, float, float]] = {}
    worst = 0.0
    for k in range(600):
        t = k * h
        if k in predicted:
            worst = max(worst, *(abs(a - b) for a, b in zip(predicted[k], plant.true_pose, strict=True)))
        if t >= prediction.predictor.horizon:  # before, the model is extended back from its start
            predicted[k + steps_ahead] = prediction.predict(plant.measured_pose, t)
        left, right = wheel_speeds(*_commands(k), VEHICLE)
        plant.step(t, h, *prediction.applied(t, left, right, ReferenceSample(0, 0, 0, 0.5, 0, 0.2, 0.1)))
    assert len(predicted) > 500 and worst < 1e-9


def _scenario(response: Response | None, predict: bool, stop: float) -> Scenario:
    base = load_scenario("paper-circle").replace(tracker=GAINS, plant={"dead_time": 0.2, "wheel_lag": 0.1})
    return dataclasses.replace(base, response=response, predict=predict, stop_time=stop)


def test_the_batch_refuses_an_alignment_hold_off_the_grid() -> None:
    # kills: the hold rounded to whole steps without a word
    odd = dataclasses.replace(SKID, yaw_dead_time=0.105, pose_delay=0.0)
    with pytest.raises(ValueError, match="the channel alignment's hold 0.14"):
        simulate_batch(BatchRuns.from_scenarios([_scenario(odd, True, 1.0)]), 0.01, 1.0)
    simulate_batch(BatchRuns.from_scenarios([_scenario(odd, False, 1.0)]), 0.01, 1.0)  # no prediction: fine


@dataclasses.dataclass(frozen=True)
class _NearestWheelPlant(Scenario):
    """In-process, the plant the co-simulation runs for a response: AGVPlant's nearest wheel model."""

    def make_plant(self) -> DiffDrivePlant:  # type: ignore[override]
        assert self.response is not None
        options = self.response.plant_options(float(self.plant["wheel_radius"]))
        wheel = dataclasses.replace(
            self.plant_options(),
            dead_time=options.dead_time,
            wheel_lag=options.wheel_lag,
            wheel_accel_max=options.wheel_accel_max,
        )
        pose = [self.plant[k] for k in ("x0", "y0", "theta0")]
        return DiffDrivePlant(*pose, self.plant_vehicle(), wheel)


@pytest.mark.parametrize("response", [SKID, CAR_LIKE], ids=["skid", "car-like"])
def test_cosim_sends_the_aligned_wheel_speeds_as_the_in_process_loop(fmu_dir, response: Response) -> None:
    # kills: the co-simulation master setting AGVPlant's inputs to the tracker's own wheel speeds;
    # (car-like) the master mapping with the reference's yaw rate or 0 for its speed
    scenario = _scenario(dataclasses.replace(response, pose_delay=0.0), True, 5.0).replace(
        reference={"v_ref0": 0.3}  # not the circle's 0.2 rad/s: the master must pass the speed
    )
    fmus = {name: fmu_dir / f"{name}.fmu" for name in ("AGVReference", "AGVTracker", "AGVPlant")}
    co = cosimulate(scenario, fmus=fmus, nearest_wheel_model=True)
    nearest = _NearestWheelPlant(**{f.name: getattr(scenario, f.name) for f in dataclasses.fields(scenario)})
    alone = simulate(nearest)
    assert alone.diverged_at is None
    assert np.max(np.abs(co.data - alone.data)) < 1e-12
