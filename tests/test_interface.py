"""One declaration per FMU interface: the built FMUs, the slaves, the documentation, the SSP
package and the scenario defaults all say what agvfmu.fmi.interface declares, and the
declaration itself agrees with the core objects it adapts."""

import dataclasses
import html
import inspect
import zipfile

import pytest
from fmpy import read_model_description

from agvfmu.core import (
    DEFAULT_GAINS,
    PAPER_CIRCLE_GAINS,
    PlantOptions,
    TrackerOutput,
    Vehicle,
    make_reference,
)
from agvfmu.core.law import law_equations
from agvfmu.errors import BuildError
from agvfmu.fmi.build import load_slave
from agvfmu.fmi.docs import plain_text
from agvfmu.fmi.interface import (
    CONNECTIONS,
    DEFAULT_EXPERIMENT,
    INTERFACES,
    PLANT,
    REFERENCE,
    ROUTE_TABLE_COLUMNS,
    ROUTE_TABLE_ROWS,
    TRACKER,
    FmuInterface,
    VariableSpec,
)
from agvfmu.sim.scenarios import load_scenario, scenario_from_dict
from agvfmu.sim.ssp import COMPONENTS
from agvfmu.sim.ssp import CONNECTIONS as SSP_CONNECTIONS

_FMI_TYPE = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String"}


@pytest.mark.parametrize("name", list(INTERFACES))
def test_the_built_model_description_is_the_declared_interface(fmu_dir, name):
    interface = INTERFACES[name]
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    assert md.coSimulation.modelIdentifier == name
    assert [v.name for v in md.modelVariables] == [s.name for s in interface.variables]
    for position, (variable, spec) in enumerate(zip(md.modelVariables, interface.variables, strict=True)):
        assert (
            variable.valueReference == interface.value_reference(spec.name) == position + 1
        )  # from 1, in order
        assert (variable.type, variable.causality, variable.variability) == (
            _FMI_TYPE[spec.type],
            spec.causality,
            spec.variability,
        )
        assert variable.description == spec.description
        assert variable.unit == spec.unit
        if spec.min is not None:
            assert float(variable.min) == spec.min
        if spec.causality != "output":
            start = variable.start
            if spec.type == "Real":
                assert float(start) == spec.start
            elif spec.type == "Integer":
                assert int(start) == spec.start
            else:
                assert start == spec.start
    experiment = md.defaultExperiment
    assert (float(experiment.startTime), float(experiment.stopTime), float(experiment.stepSize)) == (
        DEFAULT_EXPERIMENT.start_time,
        DEFAULT_EXPERIMENT.stop_time,
        DEFAULT_EXPERIMENT.step_size,
    )


def test_the_declared_defaults_are_the_cores():
    starts = TRACKER.parameter_starts()
    assert DEFAULT_GAINS == PAPER_CIRCLE_GAINS
    assert [starts[k] for k in ("k1", "k2", "k3", "k4")] == [1.4, 1.4, 25.0, 5.0]
    vehicle = Vehicle()
    assert (starts["wheel_radius"], starts["track_width"], starts["wheel_speed_max"]) == (
        vehicle.wheel_radius,
        vehicle.track_width,
        vehicle.wheel_speed_max,
    )
    plant = PLANT.parameter_starts()
    for field in dataclasses.fields(PlantOptions):
        assert plant[field.name] == field.default, field.name
    assert PLANT["noise_seed"].type == "Integer"
    defaults = {n: p.default for n, p in inspect.signature(make_reference).parameters.items()}
    assert REFERENCE.parameter_starts()["route"] == defaults["route"] == ""
    assert REFERENCE.parameter_starts()["ramp_time"] == defaults["ramp_time"]


def test_a_scenario_that_gives_nothing_gets_the_declared_starts():
    scenario = scenario_from_dict({"name": "bare"})
    assert scenario.reference == REFERENCE.parameter_starts()
    assert scenario.tracker == TRACKER.parameter_starts()
    assert scenario.plant == PLANT.parameter_starts()
    assert (scenario.step, scenario.stop_time) == (DEFAULT_EXPERIMENT.step_size, DEFAULT_EXPERIMENT.stop_time)


def test_every_scenario_parameter_is_a_declared_parameter():
    for name in ("paper-circle", "warehouse-route"):
        scenario = load_scenario(name)
        for model, values in scenario.fmu_parameters().items():
            assert set(values) == set(INTERFACES[model].parameter_starts()), (name, model)
            # the rest are the route table, the numeric encoding of the route a scenario gives
            encodings = set(INTERFACES[model].parameters) - set(values)
            assert all(INTERFACES[model][n].encodes == "route" for n in encodings), (name, model)


def test_the_contract_with_the_core():
    assert TRACKER.outputs == TrackerOutput._fields
    table = tuple(f"{c}_{row}" for c in ROUTE_TABLE_COLUMNS for row in range(1, ROUTE_TABLE_ROWS + 1))
    assert REFERENCE.parameters == tuple(inspect.signature(make_reference).parameters) + table
    # every input of an FMU is fed by exactly one connection from another FMU's output
    fed = {(end, name) for _, _, end, name in CONNECTIONS}
    for model, interface in INTERFACES.items():
        assert {(model, n) for n in interface.inputs} <= fed
    for start, output, end, name in CONNECTIONS:
        assert output in INTERFACES[start].outputs and name in INTERFACES[end].inputs
        assert INTERFACES[start][output].unit == INTERFACES[end][name].unit
    assert {(COMPONENTS[a], o, COMPONENTS[b], i) for a, o, b, i in SSP_CONNECTIONS} == set(CONNECTIONS)


@pytest.mark.parametrize(
    "variables, message",
    [
        ((VariableSpec("a", "Real", "input", "a", "Length", 0.0),) * 2, "declared twice"),
        (
            (VariableSpec("y", "Real", "output", "y", "Length", depends_on=("nothing",)),),
            "depends on undeclared",
        ),
    ],
)
def test_a_bad_interface_is_refused(variables, message):
    with pytest.raises(ValueError, match=message):
        FmuInterface("Bad", "bad", variables)


@pytest.mark.parametrize(
    "arguments, message",
    [
        (("x", "Real", "input", "no unit", None, 0.0), "declared type"),
        (("x", "Real", "output", "an output with a start", "Length", 0.0), "start value"),
        (("x", "Real", "parameter", "a parameter without a start", "Length"), "start value"),
        (("x", "Float", "input", "an unknown type", "Length", 0.0), "unknown"),
    ],
)
def test_a_bad_variable_is_refused(arguments, message):
    with pytest.raises(ValueError, match=message):
        VariableSpec(*arguments)


def test_the_build_refuses_a_slave_that_registers_other_variables(tmp_path):
    script = tmp_path / "agv_tracker.py"
    script.write_text(
        "from pythonfmu.variables import Real\n"
        "from pythonfmu.enums import Fmi2Causality\n"
        "from agvfmu.fmi.interface import TRACKER\n"
        "from agvfmu.fmi.slave import AgvSlave\n"
        "class AGVTracker(AgvSlave):\n"
        "    interface = TRACKER\n"
        "    def __init__(self, **kwargs):\n"
        "        super().__init__(**kwargs)\n"
        "        self.extra = 0.0\n"
        "        self.register_variable(Real('extra', causality=Fmi2Causality.output))\n"
        "    def output_getter(self, name):\n"
        "        return lambda: 0.0\n"
    )
    with pytest.raises(BuildError, match="does not register AGVTracker's interface"):
        load_slave(script)


def test_the_documentation_shows_the_law_as_the_code_has_it(fmu_dir):
    with zipfile.ZipFile(fmu_dir / "AGVTracker.fmu") as fmu:
        page = html.unescape(fmu.read("documentation/index.html").decode())
    body = inspect.getsource(law_equations).split('"""')[-1]  # the code after the docstring
    assert body.strip() in page
    assert ":func:" not in page and ":class:" not in page and ":mod:" not in page
    assert plain_text(":func:`~agvfmu.core.track` and :class:`agvfmu.core.Gains`") == (
        "track and agvfmu.core.Gains"
    )
