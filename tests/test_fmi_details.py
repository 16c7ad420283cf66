"""The FMI details every host meets, the same in both families (pythonfmu, native C) and in both
FMI versions: value references from 1 (FMI 3.0's time 0), values readable while instantiated in
FMI 3.0, the error state after an Error, the stop time, the communication-point check, and the
route given as a String or as its numeric table (FMI 3.0: three arrays) giving the same
reference."""

import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from agvfmu.core import make_reference
from agvfmu.fmi.instance import FMUInstance
from agvfmu.fmi.interface import (
    FIRST_VALUE_REFERENCE,
    INTERFACES,
    ROUTE_TABLE_COLUMNS,
    ROUTE_TABLE_ROWS,
    route_table_values,
)
from agvfmu.fmi.native.build import NATIVE_MODELS, fmu_file

pytestmark = pytest.mark.build

ERROR = 3
FAMILIES = ["pythonfmu", "native-2.0", "native-3.0"]
ROUTE = "line 4; arc 1 90; line 1; arc 0.8 -90; line 2"


def _path(fmu_dir, native_dir, family, model):
    if family == "pythonfmu":
        return fmu_dir / f"{model}.fmu"
    return native_dir / fmu_file(NATIVE_MODELS[model], family.split("-")[1])


@pytest.fixture(params=FAMILIES)
def family(request):
    return request.param


def _refused(fmu, call, *args, words=()):
    before = len(fmu.messages)
    with pytest.raises(FMICallException) as caught:
        getattr(fmu.fmu, call)(*args)
    assert caught.value.status == ERROR, call
    said = " ".join(fmu.messages[before:])
    assert all(w in said for w in words), (call, fmu.messages[before:])


@pytest.mark.parametrize("model", list(INTERFACES))
def test_value_references_start_at_1_and_fmi3_time_is_0(fmu_dir, native_dir, family, model):
    md = read_model_description(str(_path(fmu_dir, native_dir, family, model)))
    references = {v.name: v.valueReference for v in md.modelVariables}
    interface = INTERFACES[model]
    if family == "native-3.0":
        assert md.modelVariables[0].name == "time" and references.pop("time") == 0
    for spec in interface.variables:
        if family == "native-3.0" and spec.array:  # an array: its first element's value reference
            assert references[spec.array] == interface.value_reference(f"{spec.array}_1")
        else:
            assert references[spec.name] == interface.value_reference(spec.name)
    assert min(references.values()) == FIRST_VALUE_REFERENCE == 1


@pytest.mark.parametrize("model", list(INTERFACES))
def test_after_an_error_only_reading_reset_and_free_remain(fmu_dir, native_dir, family, model):
    """The standard's error state, in both families (the pythonfmu FMUs used to step on)."""
    with FMUInstance(_path(fmu_dir, native_dir, family, model)) as fmu:
        fmu.setup({})
        output = fmu.refs((INTERFACES[model].outputs[0],))
        _refused(fmu, "doStep", 0.5, 0.01, words=("t = 0.5",))  # the communication-point check
        _refused(fmu, "doStep", 0.0, 0.01, words=("DoStep", "error"))  # "error state", "state error"
        _refused(fmu, "terminate", words=("Terminate", "error"))
        assert len(fmu.fmu.getReal(output)) == 1  # values can still be read
        fmu.call("reset")
        fmu.fmu.setupExperiment(startTime=0.0)
        fmu.fmu.enterInitializationMode()
        fmu.fmu.exitInitializationMode()
        fmu.fmu.doStep(0.0, 0.01)  # a reset instance is whole again


@pytest.mark.parametrize("model", list(INTERFACES))
def test_the_communication_point_is_checked(fmu_dir, native_dir, family, model):
    with FMUInstance(_path(fmu_dir, native_dir, family, model)) as fmu:
        fmu.setup({})
        for k in range(3):
            fmu.fmu.doStep(k * 0.01, 0.01)
        fmu.fmu.doStep(0.03 + 1e-13, 0.01)  # within the tolerance (1e-10 relative): accepted
        _refused(fmu, "doStep", 0.03, 0.01, words=("refused", "the FMU is at t = 0.04"))


@pytest.mark.parametrize("model", list(INTERFACES))
def test_no_step_goes_past_the_stop_time(fmu_dir, native_dir, family, model):
    with FMUInstance(_path(fmu_dir, native_dir, family, model)) as fmu:
        fmu.fmu.instantiate(callbacks=fmu._callbacks, loggingOn=True)
        fmu._instantiated = True
        fmu.fmu.setupExperiment(startTime=0.0, stopTime=0.02)
        fmu.fmu.enterInitializationMode()
        fmu.fmu.exitInitializationMode()
        fmu._initialized = True
        fmu.fmu.doStep(0.0, 0.01)
        fmu.fmu.doStep(0.01, 0.01)  # ends exactly at the stop time: allowed
        _refused(fmu, "doStep", 0.02, 0.01, words=("stop time",))


@pytest.mark.parametrize("model", list(INTERFACES))
def test_without_a_stop_time_steps_go_on(fmu_dir, native_dir, family, model):
    with FMUInstance(_path(fmu_dir, native_dir, family, model)) as fmu:
        fmu.setup({})  # setupExperiment without a stop time
        for k in range(5):
            fmu.fmu.doStep(k * 10.0, 10.0)


@pytest.mark.parametrize("model", list(INTERFACES))
def test_fmi3_values_are_readable_while_instantiated(native_dir, model):
    """fmi3GetFloat64 in the Instantiated state, as the Reference FMUs allow (FMI 2.0 does not)."""
    with FMUInstance(native_dir / fmu_file(NATIVE_MODELS[model], "3.0")) as fmu:
        fmu.fmu.instantiate(callbacks=fmu._callbacks, loggingOn=True)
        fmu._instantiated = True
        names = INTERFACES[model].outputs[:2]
        values = fmu.fmu.getFloat64(fmu.refs(names))
        assert all(math.isfinite(v) for v in values)
        assert fmu.fmu.getFloat64([0]) == [0.0]  # time
        fmu.fmu.setupExperiment(startTime=0.0)
        fmu.fmu.enterInitializationMode()
        fmu.fmu.exitInitializationMode()
        fmu._initialized = True
        assert fmu.fmu.getFloat64(fmu.refs(names)) == values  # the same outputs once initialized


# -- the route: a String or its table -------------------------------------------------------------

START = {"x_ref0": 0.5, "y_ref0": -0.2, "theta_ref0": 0.3, "v_ref0": 0.5, "ramp_time": 1.5}


def _sampled(fmu, steps=400, h=0.05):
    names = INTERFACES["AGVReference"].outputs
    refs = fmu.refs(names)
    rows = [fmu.fmu.getReal(refs)]
    for k in range(steps):
        fmu.fmu.doStep(k * h, h)
        rows.append(fmu.fmu.getReal(refs))
    return np.array(rows)


def _table_setter(fmu, family):
    """Sets the route table: scalars in FMI 2.0, the three arrays in FMI 3.0."""
    table = route_table_values(ROUTE)

    def set_table():
        if family == "native-3.0":
            for column in ROUTE_TABLE_COLUMNS:
                values = [table.get(f"{column}_{row}", 0.0) for row in range(1, ROUTE_TABLE_ROWS + 1)]
                fmu.fmu.setFloat64([fmu.variables[column].valueReference], values)
        else:
            for name, value in table.items():
                fmu.set_value(name, value)

    return set_table


def _reference(fmu_dir, native_dir, family, route=None, table=False):
    fmu = FMUInstance(_path(fmu_dir, native_dir, family, "AGVReference"))
    fmu.fmu.instantiate(callbacks=fmu._callbacks, loggingOn=True)
    fmu._instantiated = True
    fmu.fmu.setupExperiment(startTime=0.0)
    fmu.fmu.enterInitializationMode()
    for name, value in START.items():
        fmu.set_value(name, value)
    if route is not None:
        fmu.set_value("route", route)
    if table:
        _table_setter(fmu, family)()
    return fmu


def test_the_route_as_a_string_and_as_its_table_give_the_same_reference(fmu_dir, native_dir, family):
    with _reference(fmu_dir, native_dir, family, route=ROUTE) as by_string:
        by_string.fmu.exitInitializationMode()
        by_string._initialized = True
        from_string = _sampled(by_string)
    with _reference(fmu_dir, native_dir, family, table=True) as by_table:
        by_table.fmu.exitInitializationMode()
        by_table._initialized = True
        from_table = _sampled(by_table)
    np.testing.assert_array_equal(from_table, from_string)  # bit for bit
    core = make_reference(**{**START, "omega_ref0": 0.0, "route": ROUTE})
    np.testing.assert_allclose(from_table[-1], core.sample(400 * 0.05), rtol=0, atol=1e-9)
    assert from_table[200, 0] > 2.0  # it moved along the route


def test_a_route_given_both_ways_is_refused_naming_both(fmu_dir, native_dir, family):
    with _reference(fmu_dir, native_dir, family, route=ROUTE, table=True) as fmu:
        _refused(fmu, "exitInitializationMode", words=("both as a string and as the route table",))


@pytest.mark.parametrize(
    "rows, words",
    [
        ({"route_length_1": 4.0, "route_length_3": 1.0}, "row 3 follows the empty row 2"),
        ({"route_length_1": 4.0, "route_radius_1": 1.0}, "a line is (length, 0, 0)"),
        ({"route_radius_1": 1.0}, "row 1: Arc.angle must not be 0"),
        ({"route_angle_1": 1.0}, "row 1: Arc.radius must be > 0"),
        ({"route_length_1": -1.0}, "row 1: Line.length must be > 0"),
    ],
)
def test_a_bad_route_table_is_refused_naming_the_row(fmu_dir, native_dir, family, rows, words):
    with _reference(fmu_dir, native_dir, family) as fmu:
        for name, value in rows.items():
            if family == "native-3.0":
                column, row = name.rsplit("_", 1)
                values = [0.0] * ROUTE_TABLE_ROWS
                values[int(row) - 1] = value
                current = fmu.fmu.getFloat64([fmu.variables[column].valueReference], nValues=ROUTE_TABLE_ROWS)
                values = [v or c for v, c in zip(values, current, strict=True)]
                fmu.fmu.setFloat64([fmu.variables[column].valueReference], values)
            else:
                fmu.set_value(name, value)
        _refused(fmu, "exitInitializationMode", words=(words,))


def test_an_fmi3_array_is_set_and_read_whole_and_its_elements_have_no_value_reference(native_dir):
    with FMUInstance(native_dir / fmu_file(NATIVE_MODELS["AGVReference"], "3.0")) as fmu:
        fmu.fmu.instantiate(callbacks=fmu._callbacks, loggingOn=True)
        fmu._instantiated = True
        vr = fmu.variables["route_length"].valueReference
        values = [float(i) for i in range(ROUTE_TABLE_ROWS)]
        fmu.fmu.setFloat64([vr], values)
        assert list(fmu.fmu.getFloat64([vr], nValues=ROUTE_TABLE_ROWS)) == values
        _refused(fmu, "setFloat64", [vr], values[:3], words=("3 values", "hold 16"))
        fmu.call("reset")
        _refused(fmu, "getFloat64", [vr + 1], words=("no Float64 variable has value reference",))
