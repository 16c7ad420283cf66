"""The native tracker: C generated from the one law, FMI 2.0 and 3.0, no Python on the host."""

import math
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from agvfmu.core import Gains, ReferenceSample, Vehicle, track
from agvfmu.errors import CoSimulationError
from agvfmu.fmi.instance import FMUInstance
from agvfmu.fmi.native import codegen
from agvfmu.fmi.native.build import FMU_FILES
from agvfmu.sim.cosim import cosimulate
from agvfmu.sim.scenarios import list_scenarios, load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.sim.ssp import pack_ssp, read_ssp_scenario
from agvfmu.tools.bench.native import compile_tracker_host, run_tracker_host, tracker_step_costs

INPUTS = codegen.INPUTS
REAL_OUTPUTS = codegen.OUTPUTS[:-1]


def test_generated_c_is_what_the_law_generates_now():
    for path, text in codegen.generated_sources().items():
        assert path.read_text() == text, f"{path.name} is stale: run python -m agvfmu.fmi.native.codegen"


def test_the_generated_law_follows_the_python_definition():
    """A change to the law in Python must show in the C: the generator really reads it."""
    law = codegen.generate_law_header()
    assert "agv_wrap_angle(theta_ref - theta)" in law and "domega_ref" in law and "dv_ref" in law
    assert "sqrt" in law and "pow(" not in law


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_native_fmus_validate_and_match_the_python_trackers_description(native_dir, fmu_dir, version):
    path = native_dir / FMU_FILES[version]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True, validate_model_structure=True)
    assert md.fmiVersion == version
    python = read_model_description(str(fmu_dir / "AGVTracker.fmu"))
    ours = {v.name: v for v in md.modelVariables if v.name != "time"}
    theirs = {v.name: v for v in python.modelVariables}
    assert set(ours) == set(theirs)
    for name, v in theirs.items():
        assert (ours[name].causality, ours[name].unit, ours[name].valueReference) == (
            v.causality,
            v.unit,
            v.valueReference,
        ), name
        assert ours[name].description == v.description
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    assert {
        "sources/agv_tracker_native.c",
        "sources/agv_tracker_law.h",
        "sources/agv_tracker_model.h",
    } <= names
    assert ("sources/buildDescription.xml" in names) == (version == "3.0")


def _random_cases(n, seed=7):
    rng = np.random.default_rng(seed)
    inputs = np.column_stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-20, 20, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-20, 20, n),
        ]
    )
    return inputs


def _python(inputs, gains, vehicle):
    ref = ReferenceSample(*(inputs[:, i] for i in range(7)))
    return track(ref, inputs[:, 7], inputs[:, 8], inputs[:, 9], gains, vehicle)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_native_and_python_agree_on_ten_thousand_random_inputs(native_dir, version):
    gains, vehicle = Gains(1.7, 0.9, 14.0, 3.5), Vehicle(0.08, 0.42, wheel_speed_max=30.0)
    parameters = {
        "k1": 1.7,
        "k2": 0.9,
        "k3": 14.0,
        "k4": 3.5,
        "wheel_radius": 0.08,
        "track_width": 0.42,
        "wheel_speed_max": 30.0,
    }
    inputs = _random_cases(10_000)
    expected = _python(inputs, gains, vehicle)
    with FMUInstance(native_dir / FMU_FILES[version]) as tracker:
        tracker.setup(parameters)
        vr_in, vr_out, vr_sat = tracker.refs(INPUTS), tracker.refs(REAL_OUTPUTS), tracker.refs(("saturated",))
        got, sat = [], []
        for row in inputs:
            tracker.fmu.setReal(vr_in, list(row))
            got.append(tracker.fmu.getReal(vr_out))
            sat.append(bool(tracker.fmu.getBoolean(vr_sat)[0]))
    got = np.array(got)
    for i, name in enumerate(REAL_OUTPUTS):
        np.testing.assert_allclose(got[:, i], getattr(expected, name), rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(sat, expected.saturated)
    assert 0 < sum(sat) < len(sat)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize("name", list_scenarios())
def test_native_tracker_closed_loop_csv_matches_on_every_scenario(fmu_dir, native_dir, version, name):
    scenario = load_scenario(name)
    native = cosimulate(scenario, fmu_dir, fmus={"AGVTracker": native_dir / FMU_FILES[version]})
    np.testing.assert_allclose(native.data, simulate(scenario).data, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(native.saturated, simulate(scenario).saturated)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize(
    "parameter, value",
    [("k1", 0.0), ("k3", -2.0), ("track_width", 0.0), ("wheel_speed_max", -1.0), ("k2", math.inf)],
)
def test_native_refuses_invalid_parameters_at_exit_initialization(native_dir, version, parameter, value):
    with FMUInstance(native_dir / FMU_FILES[version]) as tracker:
        with pytest.raises(
            CoSimulationError, match=rf"exitInitializationMode failed \(error\)[\s\S]*{parameter}"
        ):
            tracker.setup({parameter: value})
        with pytest.raises(FMICallException) as step:
            tracker.fmu.doStep(0.0, 0.01)
        assert step.value.status == 3


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_native_reset_and_instances_are_independent(native_dir, version):
    path = native_dir / FMU_FILES[version]
    rows = _random_cases(50, seed=3)
    with FMUInstance(path, "a") as a, FMUInstance(path, "b") as b:
        a.setup({"k3": 5.0})
        b.setup({"k3": 30.0})
        vr_in, vr_out = a.refs(INPUTS), a.refs(REAL_OUTPUTS)
        outs_a, outs_b = [], []
        for k, row in enumerate(rows):
            for inst, outs in ((a, outs_a), (b, outs_b)):
                inst.fmu.setReal(vr_in, list(row))
                outs.append(inst.fmu.getReal(vr_out))
                inst.fmu.doStep(k * 0.01, 0.01)
        assert outs_a != outs_b
        a.call("reset")
        a.call("setupExperiment", None, 0.0)
        a.call("enterInitializationMode")
        a.set_value("k3", 30.0)
        a.call("exitInitializationMode")
        again = []
        for k, row in enumerate(rows):
            a.fmu.setReal(vr_in, list(row))
            again.append(a.fmu.getReal(vr_out))
            a.fmu.doStep(k * 0.01, 0.01)
        assert again == outs_b


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hosts")
    return {v: compile_tracker_host(v, folder / f"tracker_host_{v[0]}") for v in ("2.0", "3.0")}


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_native_runs_in_a_c_host_with_no_python_environment_at_all(hosts, native_dir, tmp_path, version):
    inputs = _random_cases(2000, seed=11)
    parameters = {"k1": 3.0, "k2": 3.0, "k3": 10.0, "k4": 4.0, "wheel_speed_max": 25.0}
    out, _ = run_tracker_host(
        hosts[version], native_dir / FMU_FILES[version], tmp_path, inputs, parameters, env={}
    )  # no PATH, no PYTHONHOME, no LD_PRELOAD: nothing
    expected = _python(inputs, Gains(3.0, 3.0, 10.0, 4.0), Vehicle(0.1, 0.5, 25.0))
    for i, name in enumerate(REAL_OUTPUTS):
        np.testing.assert_allclose(out[:, i], getattr(expected, name), rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(out[:, -1].astype(bool), expected.saturated)


def test_the_ssp_package_and_fmpy_take_the_native_tracker(fmu_dir, native_dir, tmp_path):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd, read_ssv

    package = pack_ssp(fmu_dir, tmp_path / "native.ssp", tracker=native_dir / FMU_FILES["2.0"])
    read_ssd(str(package), validate=True)
    scenario, fmus = read_ssp_scenario(package, "paper-circle", tmp_path / "unzipped")
    assert fmus["AGVTracker"].name == "AGVTrackerNative.fmu"
    np.testing.assert_allclose(cosimulate(scenario, fmus=fmus).data, simulate(scenario).data, atol=1e-9)
    parameters = read_ssv(str(package), resource="resources/paper-circle.ssv")
    parameters.parameters = [p for p in parameters.parameters if p.type != "String"]
    result = simulate_ssp(str(package), stop_time=20.0, step_size=0.01, parameter_set=parameters)
    assert abs(result["tracker.y_e"][-1]) < 1e-6


def test_step_cost_benchmark_measures_both_trackers(fmu_dir, native_dir):
    figures = tracker_step_costs(fmu_dir / "AGVTracker.fmu", native_dir / FMU_FILES["2.0"], quick=True)
    for key in ("native_chost_step_us", "pythonfmu_chost_step_us", "native_fmpy_step_us"):
        assert figures[key] > 0.0 and math.isfinite(figures[key])


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_the_gateways_fmu_mode_takes_the_native_tracker(native_dir, version):
    from agvfmu.mavlink.control import FMULaw, InProcessLaw
    from agvfmu.mavlink.frames import Pose

    scenario = load_scenario("paper-circle").replace(tracker={"wheel_speed_max": 20.0})
    inline, native = InProcessLaw(scenario), FMULaw(native_dir / FMU_FILES[version], scenario)
    try:
        for row in _random_cases(300, seed=5):
            reference, pose = ReferenceSample(*row[:7]), Pose(*row[7:])
            got, expected = native(reference, pose), inline(reference, pose)
            assert got.saturated == expected.saturated
            np.testing.assert_allclose(got[:7], expected[:7], rtol=1e-12, atol=1e-12)
    finally:
        native.close()
