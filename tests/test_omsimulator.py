"""The SSP package as OpenModelica's OMSimulator imports it.

OMSimulator cannot be installed on this project's machines: its PyPI packages (omsimulator
3.0.0.post198 and every earlier one) are source archives whose build downloads OMSimulator's
binaries from build.openmodelica.org, and the machines reach only the package registries;
Debian has no OMSimulator package. So these tests check the package against what OMSimulator's
importer needs, as its own exported SSDs and its test suite show it (the three things it
refused or dropped before: no FixedStepMaster annotation on the system, String start values,
value reference 0), and run OMSimulator itself on every scenario where it is installed.
"""

import zipfile
from xml.etree import ElementTree as ET

import pytest
from fmpy import read_model_description

from agvfmu.sim.scenarios import list_scenarios, load_scenario
from agvfmu.sim.ssp import NS, pack_ssp

pytestmark = pytest.mark.build


@pytest.fixture(scope="module")
def package(fmu_dir, tmp_path_factory):
    return pack_ssp(fmu_dir, tmp_path_factory.mktemp("oms") / "AGVClosedLoop.ssp")


def test_the_system_names_omsimulators_fixed_step_master(package):
    with zipfile.ZipFile(package) as archive:
        root = ET.fromstring(archive.read("SystemStructure.ssd"))
    system = root.find("ssd:System", NS)
    # OMSimulator's importer takes the system's kind from this annotation ("oms-ma": a weakly
    # coupled co-simulation system); without it the import stopped with "[NewSystem] internal error"
    annotation = system.find("ssd:Annotations/ssc:Annotation", NS)
    assert annotation.get("type") == "org.openmodelica"
    master = annotation.find("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == 0.01
    assert list(system)[-1].tag == f"{{{NS['ssd']}}}Annotations"  # the last child, where the schema has it


def test_parameters_are_bound_per_component_as_numbers(package):
    with zipfile.ZipFile(package) as archive:
        for name in [n for n in archive.namelist() if n.endswith(".ssd")]:
            root = ET.fromstring(archive.read(name))
            for component in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
                values = component.findall(".//ssv:Parameter/*", NS)
                assert values and {v.tag.split("}")[1] for v in values} <= {"Real", "Integer"}, (
                    name,
                    component,
                )


def test_no_fmu_has_a_variable_with_value_reference_0(fmu_dir, native_dir):
    """OMSimulator took value references for 1-based indices and refused the FMI 3.0 tracker's 0."""
    from agvfmu.fmi.native.build import NATIVE_FMUS

    paths = [*fmu_dir.glob("*.fmu"), *(native_dir / name for name in NATIVE_FMUS.values())]
    for path in paths:
        md = read_model_description(str(path))
        zero = [v.name for v in md.modelVariables if v.valueReference == 0]
        assert zero in ([], ["time"]), (path.name, zero)  # FMI 3.0's time is 0, as in the Reference FMUs


@pytest.mark.parametrize("name", list_scenarios())
def test_omsimulator_runs_each_scenario_where_it_is_installed(package, tmp_path, name):
    """Not run here (see the module's docstring): OMSimulator's classic Python API, on a copy of
    the package whose SystemStructure.ssd is the scenario's (OMSimulator imports that one)."""
    module = pytest.importorskip(
        "OMSimulator",
        reason="OMSimulator is not installable here: its PyPI package downloads its binaries from "
        "build.openmodelica.org while it builds (see this module's docstring)",
    )
    scenario = load_scenario(name)
    single = tmp_path / f"{name}.ssp"
    with zipfile.ZipFile(package) as source, zipfile.ZipFile(single, "w") as target:
        for item in source.namelist():
            data = source.read(f"{name}.ssd" if item == "SystemStructure.ssd" else item)
            target.writestr(item, data)
    oms = module.OMSimulator()
    model, status = oms.importFile(str(single))
    assert status == 0, status
    oms.setResultFile(model, str(tmp_path / "result.mat"))
    for call in (oms.instantiate, oms.initialize, oms.simulate):
        assert call(model) == 0, call
    x, status = oms.getReal(f"{model}.AGVClosedLoop.plant.x")
    oms.terminate(model)
    oms.delete(model)
    assert status == 0 and abs(x - scenario.make_reference().sample(scenario.stop_time)[0]) < 0.05
