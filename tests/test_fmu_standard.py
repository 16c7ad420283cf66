"""The FMUs behave as FMI 2.0 says: state, reset, instances, step sizes, faults, bad input."""

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from agvfmu.core import DiffDrivePlant, ReferenceSample, Vehicle, arc_displacement, track
from agvfmu.fmi.instance import FMUInstance
from agvfmu.sim.cosim import ClosedLoop
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate

ERROR, DISCARD = 3, 2


def _rich_scenario():
    """A route, a plant with every stateful option on: state that is not in the variables."""
    return load_scenario("warehouse-route").replace(
        plant={
            "wheel_lag": 0.2,
            "dead_time": 0.13,
            "wheel_accel_max": 40.0,
            "noise_position_std": 0.002,
            "noise_heading_std": 0.002,
            "noise_seed": 11,
        },
        tracker={"wheel_speed_max": 12.0},
    )


@pytest.mark.parametrize("serialize", [False, True])
def test_loop_state_round_trip_is_bit_exact(fmu_dir, tracker_path, serialize):
    with ClosedLoop(_rich_scenario(), fmu_dir, fmus={"AGVTracker": tracker_path}) as loop:
        loop.run(300)
        state = loop.get_state()
        if serialize:
            blobs = loop.serialize_state(state)
            assert all(isinstance(b, bytes) and b for b in blobs[:-1])
        first, first_sat = loop.run(700)
        if serialize:
            state = loop.deserialize_state(blobs)
        loop.set_state(state)
        again, again_sat = loop.run(700)
    assert np.array_equal(np.array(first), np.array(again))
    assert first_sat == again_sat
    assert any(first_sat) and len(first) == 401


def test_state_restore_reproduces_noise_and_wheel_lag_exactly(fmu_dir):
    """pythonfmu's default state (variables only) would lose the generator and the wheels."""
    with ClosedLoop(_rich_scenario(), fmu_dir) as loop:
        loop.run(50)
        state = loop.get_state()
        first, _ = loop.run(60)
        loop.run(120)  # move on further, so a stale internal state would show
        loop.set_state(state)
        again, _ = loop.run(60)
    assert first == again


def test_reset_gives_the_run_of_a_fresh_instance(fmu_dir):
    scenario = _rich_scenario()
    parameters = scenario.fmu_parameters()["AGVPlant"]
    with FMUInstance(fmu_dir / "AGVPlant.fmu") as plant:
        outputs = plant.refs(("x", "y", "theta", "v", "omega"))
        wheels = plant.refs(("omega_left", "omega_right"))

        def run():
            got = []
            for k in range(80):
                plant.fmu.setReal(wheels, [5.0 + 0.1 * k, 7.0])
                plant.fmu.doStep(k * 0.01, 0.01)
                got.append(plant.fmu.getReal(outputs))
            return got

        plant.setup(parameters)
        fresh = run()
        plant.call("reset")
        plant.call("setupExperiment", None, 0.0)
        plant.call("enterInitializationMode")
        for name, value in parameters.items():
            plant.set_value(name, value)
        plant.call("exitInitializationMode")
        assert run() == fresh


def test_two_instances_in_one_process_share_nothing(fmu_dir):
    a_params = {"x0": 0.0, "noise_position_std": 0.01, "noise_seed": 1, "wheel_lag": 0.3}
    b_params = {"x0": 5.0, "noise_position_std": 0.02, "noise_seed": 2, "dead_time": 0.05}

    def alone(params, left):
        with FMUInstance(fmu_dir / "AGVPlant.fmu") as p:
            p.setup(params)
            vr_in, vr_out = p.refs(("omega_left", "omega_right")), p.refs(("x", "y", "theta"))
            out = []
            for k in range(100):
                p.fmu.setReal(vr_in, [left, 3.0])
                p.fmu.doStep(k * 0.01, 0.01)
                out.append(p.fmu.getReal(vr_out))
            return out

    expected_a, expected_b = alone(a_params, 4.0), alone(b_params, -2.0)
    with FMUInstance(fmu_dir / "AGVPlant.fmu", "a") as a, FMUInstance(fmu_dir / "AGVPlant.fmu", "b") as b:
        a.setup(a_params)
        b.setup(b_params)
        got_a, got_b = [], []
        for k in range(100):
            for inst, left, got in ((a, 4.0, got_a), (b, -2.0, got_b)):
                inst.fmu.setReal(inst.refs(("omega_left", "omega_right")), [left, 3.0])
                inst.fmu.doStep(k * 0.01, 0.01)
                got.append(inst.fmu.getReal(inst.refs(("x", "y", "theta"))))
    assert got_a == expected_a and got_b == expected_b


def test_variable_step_sizes_match_the_exact_solution(fmu_dir):
    rng = np.random.default_rng(5)
    steps = rng.uniform(0.001, 0.2, 60)
    wheels = rng.uniform(-10, 10, (60, 2))
    vehicle = Vehicle(0.1, 0.5)
    with FMUInstance(fmu_dir / "AGVPlant.fmu") as plant:
        plant.setup({"x0": 1.0, "y0": -1.0, "theta0": 0.3})
        vr_in, vr_out = plant.refs(("omega_left", "omega_right")), plant.refs(("x", "y", "theta"))
        t = 0.0
        x, y, theta = 1.0, -1.0, 0.3
        for h, (left, right) in zip(steps, wheels, strict=True):
            plant.fmu.setReal(vr_in, [left, right])
            plant.fmu.doStep(t, h)
            t += h
            v, omega = 0.05 * (left + right), 0.1 * (right - left) / 0.5
            dx, dy = arc_displacement(theta, v * h, omega * h)
            x, y, theta = x + dx, y + dy, theta + omega * h
            assert plant.fmu.getReal(vr_out) == pytest.approx([x, y, theta], abs=1e-12)
    core = DiffDrivePlant(1.0, -1.0, 0.3, vehicle)
    t = 0.0
    for h, (left, right) in zip(steps, wheels, strict=True):
        core.step(t, h, left, right)
        t += h
    assert (core.x, core.y, core.theta) == pytest.approx((x, y, theta), abs=1e-12)


@pytest.mark.parametrize("name", ["AGVPlant", "AGVTracker", "AGVReference"])
@pytest.mark.parametrize(
    "t, h, words",
    [(0.0, 0.0, "step size 0.0"), (0.0, -0.01, "must be > 0"), (0.5, 0.01, "the FMU is at t = 0.0")],
)
def test_bad_step_size_or_communication_point_is_an_fmi2_error(fmu_dir, name, t, h, words):
    with FMUInstance(fmu_dir / f"{name}.fmu") as fmu:
        fmu.setup({})
        with pytest.raises(FMICallException) as caught:
            fmu.fmu.doStep(t, h)
        assert caught.value.status == ERROR
        assert any(words in m for m in fmu.messages), fmu.messages
        # FMI 2.0's error state, as the native FMUs and the Reference FMUs have it: no step
        # until a reset, which gives a fresh instance
        with pytest.raises(FMICallException) as again:
            fmu.fmu.doStep(0.0, 0.01)
        assert again.value.status == ERROR and "error state" in fmu.messages[-1]
        fmu.call("reset")
        fmu.fmu.setupExperiment(startTime=0.0)
        fmu.fmu.enterInitializationMode()
        fmu.fmu.exitInitializationMode()
        fmu.fmu.doStep(0.0, 0.01)  # after the reset a correct step works


TRACKER_INPUTS = (
    "x_ref",
    "y_ref",
    "theta_ref",
    "v_ref",
    "omega_ref",
    "dv_ref",
    "domega_ref",
    "x",
    "y",
    "theta",
)
TRACKER_OUTPUTS = ("omega_left", "omega_right", "v_cmd", "omega_cmd")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("index", [0, 4, 9])
def test_non_finite_tracker_input_stops_the_wheels_and_discards_then_recovers(tracker_path, bad, index):
    values = [1.0, 0.0, math.pi / 2, 0.2, 0.2, 0.0, 0.0, 0.5, 0.3, 2 * math.pi / 3]
    with FMUInstance(tracker_path) as tracker:
        tracker.setup({})
        vr_in, vr_out = tracker.refs(TRACKER_INPUTS), tracker.refs(TRACKER_OUTPUTS)
        broken = list(values)
        broken[index] = bad
        tracker.fmu.setReal(vr_in, broken)
        assert tracker.fmu.getReal(vr_out) == [0.0, 0.0, 0.0, 0.0]
        with pytest.raises(FMICallException) as caught:
            tracker.fmu.doStep(0.0, 0.01)
        assert caught.value.status == DISCARD
        assert any(f"{TRACKER_INPUTS[index]} = {bad!r}" in m for m in tracker.messages), tracker.messages
        tracker.fmu.setReal(vr_in, values)
        tracker.fmu.doStep(0.01, 0.01)  # recovers: a normal step, normal command
        expected = track(
            ReferenceSample(*values[:7]),
            *values[7:],
            load_scenario("paper-circle").gains(),
            Vehicle(0.1, 0.5),
        )
        assert tracker.fmu.getReal(vr_out) == pytest.approx(
            [expected.omega_left, expected.omega_right, expected.v_cmd, expected.omega_cmd], rel=1e-12
        )


def test_non_finite_wheel_input_is_a_discard_and_the_plant_does_not_move(fmu_dir):
    with FMUInstance(fmu_dir / "AGVPlant.fmu") as plant:
        plant.setup({"x0": 2.0})
        vr_in, vr_out = plant.refs(("omega_left", "omega_right")), plant.refs(("x", "y", "theta"))
        plant.fmu.setReal(vr_in, [float("nan"), 1.0])
        with pytest.raises(FMICallException) as caught:
            plant.fmu.doStep(0.0, 0.01)
        assert caught.value.status == DISCARD
        assert any("omega_left = nan" in m for m in plant.messages)
        assert plant.fmu.getReal(vr_out) == [2.0, 0.0, 0.0]
        plant.fmu.setReal(vr_in, [1.0, 1.0])
        plant.fmu.doStep(0.0, 0.01)  # the same step, retried with good input
        assert plant.fmu.getReal(vr_out)[0] == pytest.approx(2.001)


@pytest.mark.parametrize(
    "name, parameter, value",
    [
        ("AGVTracker", "k1", 0.0), ("AGVTracker", "k3", -25.0), ("AGVTracker", "k4", float("nan")),
        ("AGVTracker", "wheel_radius", 0.0), ("AGVTracker", "track_width", -0.5),
        ("AGVTracker", "wheel_speed_max", -1.0),
        ("AGVPlant", "wheel_radius", -0.1), ("AGVPlant", "dead_time", -0.2),
        ("AGVPlant", "wheel_lag", -1.0), ("AGVPlant", "wheel_speed_max", -3.0),
        ("AGVPlant", "x0", float("inf")),
        ("AGVReference", "ramp_time", -1.0), ("AGVReference", "route", "line -3"),
    ],
)  # fmt: skip
def test_invalid_parameter_is_an_error_at_exit_initialization_naming_it(fmu_dir, name, parameter, value):
    with FMUInstance(fmu_dir / f"{name}.fmu") as fmu:
        extra = {"route": "line 5"} if name == "AGVReference" and parameter == "ramp_time" else {}
        with pytest.raises(Exception, match=r"exitInitializationMode failed \(error\)") as caught:
            fmu.setup({**extra, parameter: value})
        assert parameter in str(caught.value) or "length" in str(caught.value)
        with pytest.raises(FMICallException) as step:
            fmu.fmu.doStep(0.0, 0.01)  # and no step is taken with it
        assert step.value.status == ERROR


def test_fixed_parameters_cannot_change_after_initialization(tracker_path):
    with FMUInstance(tracker_path) as tracker:
        tracker.setup({})
        with pytest.raises(Exception, match=r"setReal failed \(error\)"):
            tracker.set_value("k1", 9.0)
        assert any("parameter k1 is fixed" in m for m in tracker.messages)


def test_saturated_is_true_exactly_when_the_limit_acted(fmu_dir, tracker_path):
    scenario = load_scenario("paper-circle").replace(tracker={"wheel_speed_max": 15.0})
    with ClosedLoop(scenario, fmu_dir, fmus={"AGVTracker": tracker_path}) as loop:
        rows, saturated = loop.run(400)
    free = scenario.replace(tracker={"wheel_speed_max": 0.0})
    gains, vehicle = free.gains(), free.tracker_vehicle()
    for row, flag in zip(rows, saturated, strict=True):
        ref = ReferenceSample(*row[1:6], 0.0, 0.0)
        unlimited = track(ref, *row[6:9], gains, vehicle)
        peak = max(abs(unlimited.omega_left), abs(unlimited.omega_right))
        assert flag == (peak > 15.0)
        left, right = row[14], row[15]
        if flag:
            assert max(abs(left), abs(right)) == pytest.approx(15.0, rel=1e-12)
            assert left * unlimited.omega_right == pytest.approx(right * unlimited.omega_left)
        else:
            assert (left, right) == pytest.approx((unlimited.omega_left, unlimited.omega_right), rel=1e-12)
    assert 0 < sum(saturated) < len(saturated)
    np.testing.assert_allclose(np.array(rows), simulate(scenario, stop_time=4.0).data, atol=1e-9)
