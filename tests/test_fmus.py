"""The built FMUs: clean model descriptions, documentation, and exact agreement with the core."""

import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from agvfmu.core import Gains, ReferenceSample, Vehicle, track
from agvfmu.errors import CoSimulationError, UnknownVariableError
from agvfmu.fmi.build import build_fmu
from agvfmu.fmi.instance import FATAL, FMUInstance
from agvfmu.paths import fmu_source_dir
from agvfmu.sim.cosim import FMU_NAMES, cosimulate
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import COLUMNS, simulate
from tests.fmus.agv_tracker import FAULT

SCENARIOS = ["paper-linear", "paper-circle", "straight-line", "warehouse-route"]


@pytest.mark.parametrize("name", FMU_NAMES)
def test_model_description_is_clean(fmu_dir, name):
    path = fmu_dir / f"{name}.fmu"
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True, validate_model_structure=True)
    assert md.variableNamingConvention == "flat"
    assert md.coSimulation.modelIdentifier == name
    units = {u.name for u in md.unitDefinitions}
    types = {t.name: t for t in md.typeDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.declaredType is not None and v.declaredType.name in types, v.name
            assert v.unit in units and v.declaredType.unit == v.unit, v.name
        else:
            assert v.variability != "continuous", v.name
        if v.causality == "parameter":
            assert (v.variability, v.initial) == ("fixed", "exact") and v.start is not None
    experiment = md.defaultExperiment
    assert tuple(map(float, (experiment.startTime, experiment.stopTime, experiment.stepSize))) == (
        0.0,
        20.0,
        0.01,
    )
    outputs = {u.variable.name for u in md.outputs}
    assert outputs == {v.name for v in md.modelVariables if v.causality == "output"}
    assert {u.variable.name for u in md.initialUnknowns} == outputs


def _dependencies(md, group):
    return {u.variable.name: {d.name for d in u.dependencies} for u in getattr(md, group)}


def test_tracker_declares_units_bounds_and_true_dependencies(fmu_dir):
    md = read_model_description(str(fmu_dir / "AGVTracker.fmu"))
    variables = {v.name: v for v in md.modelVariables}
    expected_units = {
        "x_ref": "m", "y_ref": "m", "theta_ref": "rad", "v_ref": "m/s", "omega_ref": "rad/s",
        "dv_ref": "m/s2", "domega_ref": "rad/s2", "x": "m", "y": "m", "theta": "rad",
        "wheel_radius": "m", "track_width": "m", "wheel_speed_max": "rad/s",
        "omega_left": "rad/s", "omega_right": "rad/s", "v_cmd": "m/s", "omega_cmd": "rad/s",
        "x_e": "m", "y_e": "m", "theta_e": "rad",
    }  # fmt: skip
    for name, unit in expected_units.items():
        assert variables[name].unit == unit, name
    for gain in ("k1", "k2", "k3", "k4"):
        assert float(variables[gain].min) > 0.0
    assert variables["saturated"].type == "Boolean"
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    assert len(inputs) == 10
    deps = _dependencies(md, "outputs")
    assert deps["omega_left"] == deps["omega_right"] == deps["v_cmd"] == deps["saturated"] == inputs
    assert deps["theta_e"] == {"theta_ref", "theta"}
    assert deps["x_e"] == deps["y_e"] == {"x_ref", "y_ref", "x", "y", "theta"}
    assert "dv_ref" not in deps["omega_cmd"] and "v_ref" in deps["omega_cmd"]
    initial = _dependencies(md, "initialUnknowns")
    assert initial["omega_left"] == inputs | {
        "k1",
        "k2",
        "k3",
        "k4",
        "wheel_radius",
        "track_width",
        "wheel_speed_max",
    }
    assert initial["theta_e"] == {"theta_ref", "theta"}


def test_plant_and_reference_have_no_direct_feedthrough(fmu_dir):
    for name in ("AGVPlant", "AGVReference"):
        md = read_model_description(str(fmu_dir / f"{name}.fmu"))
        assert all(not deps for deps in _dependencies(md, "outputs").values())
    plant = read_model_description(str(fmu_dir / "AGVPlant.fmu"))
    assert _dependencies(plant, "initialUnknowns")["x"] >= {"x0"}
    types = {v.name: v.type for v in plant.modelVariables}
    assert types["noise_seed"] == "Integer"
    reference = read_model_description(str(fmu_dir / "AGVReference.fmu"))
    assert {v.name: v.type for v in reference.modelVariables}["route"] == "String"


@pytest.mark.parametrize("name", FMU_NAMES)
def test_each_fmu_documents_itself(fmu_dir, name):
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        page = z.read("documentation/index.html").decode()
        names = set(z.namelist())
    for v in md.modelVariables:
        assert f"<td>{v.name}</td>" in page
    assert "LD_PRELOAD" in page and "PYTHONHOME" in page and "Equations" in page
    # it carries the core it runs, and not the rest of agvfmu
    assert "resources/agvfmu/core/law.py" in names
    assert "resources/agvfmu/cosim.py" not in names


@pytest.mark.parametrize("name", SCENARIOS)
def test_fmu_cosimulation_agrees_with_the_in_process_loop(fmu_dir, name):
    scenario = load_scenario(name)
    fmus = cosimulate(scenario, fmu_dir)
    inline = simulate(scenario)
    assert (
        fmus.data.shape == inline.data.shape == (round(scenario.stop_time / scenario.step) + 1, len(COLUMNS))
    )
    for i, column in enumerate(COLUMNS):
        np.testing.assert_allclose(fmus.data[:, i], inline.data[:, i], rtol=0, atol=1e-9, err_msg=column)
    np.testing.assert_array_equal(fmus.saturated, inline.saturated)


def test_cosimulation_has_no_extra_delay_and_no_zero_first_step(fmu_dir):
    scenario = load_scenario("paper-circle")
    result = cosimulate(scenario, fmu_dir, stop_time=0.05)
    first = track(
        scenario.make_reference().sample(0.0),
        *(scenario.plant[k] for k in ("x0", "y0", "theta0")),
        scenario.gains(),
        scenario.tracker_vehicle(),
    )
    assert result["omega_left"][0] == first.omega_left != 0.0
    assert result["omega_right"][0] == first.omega_right


def test_saturation_flag_and_limit_through_the_fmus(fmu_dir):
    scenario = load_scenario("paper-circle").replace(tracker={"wheel_speed_max": 10.0})
    result = cosimulate(scenario, fmu_dir, stop_time=2.0)
    peak = np.maximum(np.abs(result["omega_left"]), np.abs(result["omega_right"]))
    assert result.saturated.any() and not result.saturated.all()
    np.testing.assert_allclose(peak[result.saturated], 10.0)
    assert np.all(peak[~result.saturated] <= 10.0)
    np.testing.assert_allclose(
        cosimulate(scenario, fmu_dir, stop_time=2.0).data, simulate(scenario, stop_time=2.0).data, atol=1e-9
    )


def test_unknown_parameter_names_are_refused(fmu_dir):
    with FMUInstance(fmu_dir / "AGVTracker.fmu") as tracker:
        with pytest.raises(UnknownVariableError, match="k5"):
            tracker.setup({"k5": 1.0})


def test_invalid_parameter_is_reported_through_the_fmu_log(fmu_dir):
    scenario = load_scenario("paper-circle")
    parameters = scenario.fmu_parameters()["AGVTracker"] | {"k1": -1.0}
    with FMUInstance(fmu_dir / "AGVTracker.fmu") as tracker:
        with pytest.raises(CoSimulationError, match=r"Gains\.k1 must be > 0") as caught:
            tracker.setup(parameters)
    assert "exitInitializationMode failed (error)" in str(caught.value)  # fmi2Error, not fmi2Fatal


def test_missing_fmu_says_how_to_build_it(tmp_path):
    with pytest.raises(CoSimulationError, match="agvfmu build"):
        cosimulate(load_scenario("paper-circle"), tmp_path)


_RUN_WITHOUT_AGVFMU = r"""
import importlib.abc, importlib.machinery, json, sys

class OnlyTheFMUsCopy(importlib.abc.MetaPathFinder):
    # hide every agvfmu but the one inside an FMU's resources folder
    def find_spec(self, name, path=None, target=None):
        if name != "agvfmu":
            return None
        dirs = [p for p in sys.path if p.rstrip("/").endswith("resources")]
        spec = importlib.machinery.PathFinder.find_spec(name, dirs)
        if spec is None:
            raise ImportError("agvfmu is not installed here")
        return spec

sys.meta_path.insert(0, OnlyTheFMUsCopy())
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path, inputs = sys.argv[1], json.loads(sys.argv[2])
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier="AGVTracker")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.setReal([vr[n] for n in inputs], list(inputs.values()))
names = ["omega_left", "omega_right", "v_cmd", "omega_cmd", "x_e", "y_e", "theta_e"]
out = dict(zip(names, fmu.getReal([vr[n] for n in names])))
fmu.doStep(0.0, 0.01)
fmu.terminate()
print(json.dumps({"out": out, "agvfmu": sys.modules["agvfmu"].__file__}))
"""


def test_the_fmu_runs_where_agvfmu_is_not_installed(fmu_dir, tmp_path):
    inputs = {
        "x_ref": 1.0,
        "y_ref": 0.0,
        "theta_ref": 1.5707963267948966,
        "v_ref": 0.2,
        "omega_ref": 0.2,
        "dv_ref": 0.01,
        "domega_ref": -0.02,
        "x": 0.5,
        "y": 0.3,
        "theta": 2.0943951023931953,
    }
    script = tmp_path / "host.py"
    script.write_text(_RUN_WITHOUT_AGVFMU)
    done = subprocess.run(
        [sys.executable, str(script), str(fmu_dir / "AGVTracker.fmu"), json.dumps(inputs)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    repo_package = Path(__file__).resolve().parents[1] / "agvfmu"
    assert not report["agvfmu"].startswith(str(repo_package))
    assert "resources" in report["agvfmu"]
    ref = ReferenceSample(
        *(inputs[k] for k in ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref"))
    )
    expected = track(
        ref, inputs["x"], inputs["y"], inputs["theta"], Gains(1.4, 1.4, 25, 5), Vehicle(0.1, 0.5)
    )
    for name, value in report["out"].items():
        assert value == getattr(expected, name), name


def test_the_core_the_fmus_carry_needs_no_numpy():
    code = (
        "import sys, agvfmu.core, agvfmu.fmi.interface, agvfmu.fmi.slave; assert 'numpy' not in sys.modules"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def _load_slave(script, class_name):
    spec = importlib.util.spec_from_file_location(f"slave_{class_name}", fmu_source_dir() / script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, class_name)(instance_name="test", resources=str(fmu_source_dir()))


def test_tracker_slave_in_process_is_the_core_law():
    slave = _load_slave("agv_tracker.py", "AGVTracker")
    vr = {v.name: v.value_reference for v in slave.vars.values()}
    values = {
        "x_ref": 1.0,
        "y_ref": 1.0,
        "theta_ref": 1.0,
        "v_ref": 0.2,
        "omega_ref": 0.2,
        "x": 1.3,
        "y": 1.0,
        "theta": 1.5,
        "k1": 3.0,
        "k2": 3.0,
        "k3": 10.0,
        "k4": 4.0,
    }
    slave.set_real([vr[k] for k in values], list(values.values()))
    slave.exit_initialization_mode()
    names = ["omega_left", "omega_right", "v_cmd", "omega_cmd", "x_e", "y_e", "theta_e"]
    got = slave.get_real([vr[n] for n in names])
    expected = track(
        ReferenceSample(1.0, 1.0, 1.0, 0.2, 0.2, 0.0, 0.0),
        1.3,
        1.0,
        1.5,
        Gains(3, 3, 10, 4),
        Vehicle(0.1, 0.5),
    )
    assert got == [getattr(expected, n) for n in names]
    # new inputs at the same instant give the new command (direct feedthrough, no stale cache)
    slave.set_real([vr["x"]], [1.25])
    again = track(
        ReferenceSample(1.0, 1.0, 1.0, 0.2, 0.2, 0.0, 0.0),
        1.25,
        1.0,
        1.5,
        Gains(3, 3, 10, 4),
        Vehicle(0.1, 0.5),
    )
    assert slave.get_real([vr["omega_left"]]) == [again.omega_left]


def test_plant_and_reference_slaves_in_process():
    plant = _load_slave("agv_plant.py", "AGVPlant")
    vr = {v.name: v.value_reference for v in plant.vars.values()}
    plant.set_real([vr["x0"], vr["y0"], vr["theta0"]], [1.0, 2.0, 0.0])
    plant.exit_initialization_mode()
    plant.set_real([vr["omega_left"], vr["omega_right"]], [2.0, 2.0])
    assert plant.do_step(0.0, 0.5)
    assert plant.get_real([vr["x"], vr["y"], vr["v"]]) == pytest.approx([1.1, 2.0, 0.2])
    plant.set_real([vr["omega_left"]], [float("nan")])
    assert plant.do_step(0.5, 0.5) is False  # refused: reported, not integrated
    reference = _load_slave("agv_reference.py", "AGVReference")
    rvr = {v.name: v.value_reference for v in reference.vars.values()}
    reference.set_string([rvr["route"]], ["line 2; arc 1 90"])
    reference.set_real([rvr["v_ref0"]], [0.5])
    reference.setup_experiment(0.0)
    reference.exit_initialization_mode()
    assert reference.do_step(0.0, 3.0)
    assert reference.get_real([rvr["v_ref"]]) == [0.5]


FAULTY_SOURCE = Path(__file__).parent / "fmus"
"""A slave script whose do_step raises (pythonfmu then returns fmi2Fatal), built by build_fmu."""

_GUARD_AFTER_FATAL = r"""
import gc, json, sys
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

path, folder = sys.argv[1], sys.argv[2]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
lines = []
callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(lambda _e, _n, s, _c, m: lines.append([s, m.decode()]))
callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
statuses = {}
for run in range(20):  # freeing pythonfmu's instance after fmi2Fatal corrupts the heap: this would crash
    unzipped = extract(path, unzipdir=f"{folder}/run{run}")
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="AGVTracker")
    fmu.instantiate(callbacks=callbacks, loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    for name, args in (("doStep", (0.0, 0.01)), ("getReal", ([vr["v_cmd"]],)),
                       ("setReal", ([vr["x"]], [1.0])), ("terminate", ())):
        try:
            getattr(fmu, name)(*args)
            statuses[name] = 0
        except FMICallException as error:
            statuses[name] = error.status
    fmu.freeInstance()
    if run == 0:
        first = list(lines)
    [[object() for _ in range(1000)] for _ in range(100)]
    gc.collect()
print(json.dumps({"statuses": statuses, "log": first}))
"""


@pytest.fixture(scope="module")
def faulty_fmu(tmp_path_factory):
    """An AGVTracker FMU whose fmi2DoStep raises, built by the project's own build."""
    return build_fmu("AGVTracker", tmp_path_factory.mktemp("faulty"), source_dir=FAULTY_SOURCE)


def _run_isolated(script_text, fmu, folder):
    """Run a script on the FMU in its own process; the FMI calls reaching the slave, in order."""
    script, calls = folder / "host.py", folder / "calls.log"
    script.write_text(script_text)
    done = subprocess.run(
        [sys.executable, str(script), str(fmu), str(folder)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "AGVFMU_TEST_CALLS": str(calls)},
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1]), calls.read_text().split()


def test_guard_makes_no_call_into_an_instance_after_fmi2_fatal(faulty_fmu, tmp_path):
    """The slave raises in do_step: fmi2Fatal; then nothing reaches it, freeing included."""
    report, calls = _run_isolated(_GUARD_AFTER_FATAL, faulty_fmu, tmp_path)
    assert report["statuses"] == {"doStep": FATAL, "getReal": FATAL, "setReal": FATAL, "terminate": FATAL}
    # what reached the slave's Python code, over the 20 runs: nothing after the raising step
    assert calls == ["setup_experiment", "do_step"] * 20
    log = report["log"]
    assert log[0][0] == FATAL and FAULT in log[0][1], log  # pythonfmu's report of the exception
    refusals = [text.split()[2] for status, text in log[1:] if status == FATAL]
    assert refusals == ["fmi2GetReal", "fmi2SetReal", "fmi2Terminate"], log
    assert all("refused" in text for _, text in log[1:4])
    assert log[4] == [1, "agvfmu guard: fmi2FreeInstance frees only the guard: the instance returned "
                         "fmi2Fatal and is left alone"]  # fmt: skip
    assert len(log) == 5


_INSTANCE_AFTER_FATAL = r"""
import gc, json, sys
from pathlib import Path
from agvfmu.errors import CoSimulationError
from agvfmu.fmi.instance import FMUInstance

errors, messages = [], []
for run in range(20):
    tracker = FMUInstance(Path(sys.argv[1]))
    with tracker:
        tracker.setup({})
        for name, args in (("doStep", (0.0, 0.01)), ("getReal", ([0],)), ("terminate", ())):
            try:
                tracker.call(name, *args)
            except CoSimulationError as error:
                errors.append(str(error).splitlines()[0])
    messages.append(list(tracker.messages))  # after close(): what it logged, if it called
    [[object() for _ in range(1000)] for _ in range(100)]
    gc.collect()
print(json.dumps({"errors": errors[:3], "n_errors": len(errors), "messages": messages}))
"""


def test_fmu_instance_remembers_fmi2_fatal_and_makes_no_further_call(faulty_fmu, tmp_path):
    """After fmi2Fatal, call() raises naming it without calling, and close() calls nothing."""
    report, calls = _run_isolated(_INSTANCE_AFTER_FATAL, faulty_fmu, tmp_path)
    assert calls == ["setup_experiment", "do_step"] * 20
    assert report["n_errors"] == 60
    failed, *refused = report["errors"]
    assert failed == "AGVTracker: doStep failed (fatal)"
    for error, name in zip(refused, ("getReal", "terminate"), strict=True):
        assert error.startswith(f"AGVTracker: {name} not called: the FMU returned fmi2Fatal earlier")
    for messages in report["messages"]:
        # the fault, and no line of the guard: no call (terminate, free included) reached it
        assert len(messages) == 1 and "[fatal]" in messages[0] and FAULT in messages[0], messages


def test_a_non_finite_output_is_never_reported_ok(fmu_dir):
    """The law overflowing on finite inputs, and a plant driven to an infinite pose: Discard, never OK."""
    from fmpy.fmi1 import FMICallException

    from agvfmu.fmi.interface import POSE_SIGNALS, TRACKER

    with FMUInstance(fmu_dir / "AGVTracker.fmu") as tracker:
        tracker.setup({})
        huge = dict.fromkeys(TRACKER.inputs, 0.0) | {"y_ref": 1e200, "v_ref": 1e200}
        tracker.fmu.setReal(tracker.refs(TRACKER.inputs), [huge[n] for n in TRACKER.inputs])
        outputs = tracker.fmu.getReal(tracker.refs(("omega_left", "omega_right", "v_cmd", "omega_cmd")))
        assert outputs == [0.0, 0.0, 0.0, 0.0]  # stopped, not nan
        with pytest.raises(FMICallException) as refused:
            tracker.fmu.doStep(0.0, 0.01)
        assert refused.value.status == 2  # fmi2Discard
        assert any("output is not finite" in m for m in tracker.messages)
    with FMUInstance(fmu_dir / "AGVPlant.fmu") as plant:
        plant.setup({})
        pose = plant.refs(POSE_SIGNALS)
        plant.fmu.setReal(plant.refs(("omega_left", "omega_right")), [1e308, -1e308])
        with pytest.raises(FMICallException) as refused:
            plant.fmu.doStep(0.0, 0.01)
        assert refused.value.status == 2
        assert plant.fmu.getReal(pose) == [0.0, 0.0, 0.0]  # the step was undone
        plant.fmu.setReal(plant.refs(("omega_left", "omega_right")), [1.0, 1.0])
        plant.fmu.doStep(0.0, 0.01)  # and the plant goes on from where it was
        assert plant.fmu.getReal(pose)[0] == pytest.approx(0.001)


def test_a_reference_that_overflows_is_discarded_not_ok(fmu_dir):
    import math

    from fmpy.fmi1 import FMICallException

    from agvfmu.fmi.interface import REFERENCE_SIGNALS

    with FMUInstance(fmu_dir / "AGVReference.fmu") as reference:
        reference.setup({"v_ref0": 1e308})
        assert reference.fmu.getReal(reference.refs(("x_ref",))) == [0.0]
        with pytest.raises(FMICallException) as refused:
            reference.fmu.doStep(0.0, 10.0)  # x_ref = 1e308 * 10 overflows
        assert refused.value.status == 2
        assert all(math.isfinite(v) for v in reference.fmu.getReal(reference.refs(REFERENCE_SIGNALS)))
