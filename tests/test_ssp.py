"""The closed loop as an SSP package: generated from the scenarios, bound where every host reads
it, run by us and by fmpy (libcosim: tests/test_libcosim.py; OMSimulator: tests/test_omsimulator.py)."""

import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssd, read_ssv, validate_tree
from lxml import etree

from agvfmu.errors import ScenarioError
from agvfmu.fmi.interface import INTERFACES
from agvfmu.sim.cosim import cosimulate
from agvfmu.sim.scenarios import list_scenarios, load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.sim.ssp import (
    COMPONENTS,
    CONNECTIONS,
    NS,
    host_parameters,
    pack_ssp,
    read_ssp_scenario,
    source_dir,
    ssp_sources,
)

SCENARIOS = ["paper-linear", "paper-circle", "straight-line", "warehouse-route"]


@pytest.fixture(scope="module")
def package(fmu_dir, tmp_path_factory):
    return pack_ssp(fmu_dir, tmp_path_factory.mktemp("ssp") / "AGVClosedLoop.ssp")


def _ssds(package):
    with zipfile.ZipFile(package) as archive:
        return {n: archive.read(n) for n in archive.namelist() if n.endswith(".ssd")}


@pytest.mark.build
def test_the_package_text_in_models_is_what_the_scenarios_generate():
    generated = ssp_sources()
    on_disk = {
        p.relative_to(source_dir()).as_posix(): p.read_text() for p in source_dir().rglob("*") if p.is_file()
    }
    assert on_disk == generated, "models/AGVClosedLoop is stale: run agvfmu.sim.ssp.write_ssp_sources()"
    for name in list_scenarios():
        assert {f"resources/{name}.ssv", f"{name}.ssd"} <= set(generated)
    # the default SSD is the default scenario's
    assert generated["SystemStructure.ssd"] == generated["paper-circle.ssd"]


@pytest.mark.build
def test_every_ssd_and_parameter_set_validates_against_the_ssp_schemas(package):
    ssd = read_ssd(str(package), validate=True)
    assert [c.name for c in ssd.system.elements] == ["reference", "tracker", "plant"]
    assert len(ssd.system.connections) == len(CONNECTIONS) == 12
    ssds = _ssds(package)
    assert set(ssds) == {"SystemStructure.ssd", *(f"{n}.ssd" for n in list_scenarios())}
    for text in ssds.values():
        validate_tree(etree.fromstring(text), "SystemStructureDescription.xsd")
    for name in list_scenarios():
        parameters = read_ssv(str(package), resource=f"resources/{name}.ssv", validate=True)
        names = {p.name for p in parameters.parameters}
        assert {"tracker.k1", "plant.x0", "reference.v_ref0"} <= names


@pytest.mark.build
def test_every_value_is_a_number(package):
    """OMSimulator does not apply String start values (and its Python API crashes on one);
    fmpy's master cannot set them: the package holds none."""
    with zipfile.ZipFile(package) as archive:
        for name in archive.namelist():
            if name.endswith((".ssd", ".ssv")):
                assert b"ssv:String" not in archive.read(name), name


@pytest.mark.build
@pytest.mark.parametrize("name", SCENARIOS)
def test_each_ssd_binds_its_scenario_to_each_component_by_its_own_names(package, fmu_dir, name):
    root = ET.fromstring(_ssds(package)[f"{name}.ssd"])
    scenario = load_scenario(name)
    wanted = host_parameters(scenario)
    for component in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
        model = COMPONENTS[component.get("name")]
        sets = component.findall(
            "ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet", NS
        )
        assert len(sets) == 1 and sets[0].get("name") == name
        bound = {}
        for parameter in sets[0].iterfind("ssv:Parameters/ssv:Parameter", NS):
            (typed,) = list(parameter)
            bound[parameter.get("name")] = typed.get("value")
        assert bound == {k: repr(v) if isinstance(v, float) else str(v) for k, v in wanted[model].items()}
        # every bound name is a parameter of the component's FMU
        variables = {v.name: v for v in read_model_description(str(fmu_dir / f"{model}.fmu")).modelVariables}
        assert all(variables[k].causality == "parameter" for k in bound)
    if name == "warehouse-route":  # the route as numbers: a line of 4 m, then an arc of 1 m and 90 degrees
        reference = wanted["AGVReference"]
        assert "route" not in reference
        assert (reference["route_length_1"], reference["route_radius_2"]) == (4.0, 1.0)
        assert reference["route_angle_2"] == pytest.approx(np.pi / 2, abs=0)


@pytest.mark.build
@pytest.mark.parametrize("name", SCENARIOS)
def test_each_ssd_carries_the_step_every_host_needs(package, name):
    root = ET.fromstring(_ssds(package)[f"{name}.ssd"])
    scenario = load_scenario(name)
    experiment = root.find("ssd:DefaultExperiment", NS)
    assert float(experiment.get("stopTime")) == scenario.stop_time
    osp = experiment.find("ssd:Annotations/ssc:Annotation[@type='com.opensimulationplatform']", NS)
    assert float(osp.find("osp:Algorithm/osp:FixedStepAlgorithm", NS).get("baseStepSize")) == scenario.step
    oms = root.find("ssd:System/ssd:Annotations/ssc:Annotation[@type='org.openmodelica']", NS)
    master = oms.find("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert (master.get("description"), float(master.get("stepSize"))) == ("oms-ma", scenario.step)


@pytest.mark.build
@pytest.mark.parametrize("name", SCENARIOS)
def test_our_master_runs_each_parameter_set_like_the_scenario(package, name):
    with tempfile.TemporaryDirectory() as unzipped:
        scenario, fmus = read_ssp_scenario(package, name, Path(unzipped))
        result = cosimulate(scenario, fmus=fmus, stop_time=10.0)
    np.testing.assert_allclose(result.data, simulate(load_scenario(name), stop_time=10.0).data, atol=1e-9)


@pytest.mark.build
@pytest.mark.parametrize("name", ["warehouse-route", "paper-circle"])
def test_a_parameter_set_carries_its_experiment_title_claim_and_route(package, name, tmp_path):
    original = load_scenario(name)
    scenario, _ = read_ssp_scenario(package, name, tmp_path)
    assert (scenario.stop_time, scenario.step) == (original.stop_time, original.step)
    assert scenario.paper_claim == original.paper_claim
    assert scenario.title.startswith(original.title)
    assert scenario.fmu_parameters() == original.fmu_parameters()  # the route's own text, too


@pytest.mark.build
def test_a_set_without_its_route_text_gives_the_tables_route(package, tmp_path):
    """The annotation's route text is a convenience: without it the table alone decides."""
    edited = tmp_path / "edited.ssp"
    with zipfile.ZipFile(package) as source, zipfile.ZipFile(edited, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "resources/warehouse-route.ssv":
                data = data.replace(b'route="line 4;', b'note="line 4;')
            target.writestr(item, data)
    scenario, _ = read_ssp_scenario(edited, "warehouse-route", tmp_path / "x")
    original = load_scenario("warehouse-route")
    assert scenario.reference["route"] != original.reference["route"]  # written out from numbers
    t = np.linspace(0.0, original.stop_time, 701)
    ours, theirs = scenario.make_reference(), original.make_reference()
    np.testing.assert_allclose([ours.sample(x) for x in t], [theirs.sample(x) for x in t], rtol=0, atol=1e-12)


@pytest.mark.build
def test_unknown_parameter_set_names_the_known_ones(package, tmp_path):
    with pytest.raises(ScenarioError, match="paper-circle"):
        read_ssp_scenario(package, "nope", tmp_path)


@pytest.mark.build
@pytest.mark.parametrize("name", SCENARIOS)
def test_fmpys_jacobi_master_runs_every_parameter_set_unchanged(package, name):
    """Every set, the warehouse route's too (its route is numbers), as the package holds it."""
    parameters = read_ssv(str(package), resource=f"resources/{name}.ssv")
    scenario = load_scenario(name)
    result = simulate_ssp(
        str(package), stop_time=scenario.stop_time, step_size=scenario.step, parameter_set=parameters
    )
    ours = simulate(scenario)
    # the documented difference: one step of delay, zeros first, so not our trajectory ...
    assert result["tracker.omega_left"][0] != pytest.approx(ours["omega_left"][0])
    # ... but the same reference (fmpy's row k holds the outputs at t_(k+1)) and the same end
    n = len(result) - 1  # fmpy accumulates time (t += h) and may stop a step early
    np.testing.assert_allclose(result["reference.x_ref"][:n], ours["x_ref"][1 : n + 1], atol=1e-9)
    for error in ("tracker.x_e", "tracker.y_e", "tracker.theta_e"):
        assert abs(result[error][-1]) < 1e-3, error
    assert np.max(np.abs(result["plant.x"][n - 100 : n] - ours["x"][n - 99 : n + 1])) < 1e-3


@pytest.mark.build
def test_packing_is_reproducible_and_readable_by_everyone(fmu_dir, tmp_path):
    first = pack_ssp(fmu_dir, tmp_path / "a" / "AGVClosedLoop.ssp")
    second = pack_ssp(fmu_dir, tmp_path / "b" / "AGVClosedLoop.ssp")
    assert first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(first) as package:
        for entry in package.infolist():
            mode = (entry.external_attr >> 16) & 0o777
            assert mode in (0o644, 0o755) and entry.date_time == (1980, 1, 1, 0, 0, 0), entry.filename


def test_the_ssp_names_only_declared_variables():
    for name in list_scenarios():
        for model, values in host_parameters(load_scenario(name)).items():
            assert set(values) <= set(INTERFACES[model].parameters), (name, model)
