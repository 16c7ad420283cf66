"""The closed loop as an SSP package: generated from the scenarios, run by us and by fmpy."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssd, read_ssv

from agvfmu.errors import ScenarioError
from agvfmu.sim.cosim import cosimulate
from agvfmu.sim.scenarios import list_scenarios, load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.sim.ssp import CONNECTIONS, pack_ssp, read_ssp_scenario, source_dir, ssp_sources


@pytest.fixture(scope="module")
def package(fmu_dir, tmp_path_factory):
    return pack_ssp(fmu_dir, tmp_path_factory.mktemp("ssp") / "AGVClosedLoop.ssp")


def test_the_package_text_in_models_is_what_the_scenarios_generate():
    generated = ssp_sources()
    on_disk = {
        p.relative_to(source_dir()).as_posix(): p.read_text() for p in source_dir().rglob("*") if p.is_file()
    }
    assert on_disk == generated, "models/AGVClosedLoop is stale: run agvfmu.sim.ssp.write_ssp_sources()"
    assert {f"resources/{n}.ssv" for n in list_scenarios()} <= set(generated)


def test_the_package_validates_against_the_ssp_schemas(package):
    ssd = read_ssd(str(package), validate=True)
    assert [c.name for c in ssd.system.elements] == ["reference", "tracker", "plant"]
    assert len(ssd.system.connections) == len(CONNECTIONS) == 12
    for name in list_scenarios():
        parameters = read_ssv(str(package), resource=f"resources/{name}.ssv", validate=True)
        names = {p.name for p in parameters.parameters}
        assert {"tracker.k1", "plant.x0", "reference.v_ref0"} <= names


@pytest.mark.parametrize("name", ["paper-linear", "paper-circle", "straight-line", "warehouse-route"])
def test_our_master_runs_each_parameter_set_like_the_scenario(package, name):
    with tempfile.TemporaryDirectory() as unzipped:
        scenario, fmus = read_ssp_scenario(package, name, Path(unzipped))
        result = cosimulate(scenario, fmus=fmus, stop_time=10.0)
    np.testing.assert_allclose(result.data, simulate(load_scenario(name), stop_time=10.0).data, atol=1e-9)


@pytest.mark.parametrize("name", ["warehouse-route", "paper-circle"])
def test_a_parameter_set_carries_its_experiment_title_and_claim(package, name, tmp_path):
    original = load_scenario(name)
    scenario, _ = read_ssp_scenario(package, name, tmp_path)
    assert (scenario.stop_time, scenario.step) == (original.stop_time, original.step)
    assert scenario.paper_claim == original.paper_claim
    assert scenario.title.startswith(original.title)
    assert scenario.fmu_parameters() == original.fmu_parameters()


def test_unknown_parameter_set_names_the_known_ones(package, tmp_path):
    with pytest.raises(ScenarioError, match="paper-circle"):
        read_ssp_scenario(package, "nope", tmp_path)


@pytest.mark.parametrize("name", ["paper-circle", "paper-linear"])
def test_fmpys_jacobi_master_still_converges_on_the_package(package, name):
    parameters = read_ssv(str(package), resource=f"resources/{name}.ssv")
    # fmpy's SSP master cannot set String parameters (the route): leave it at its default
    parameters.parameters = [p for p in parameters.parameters if p.type != "String"]
    result = simulate_ssp(str(package), stop_time=20.0, step_size=0.01, parameter_set=parameters)
    for error in ("tracker.x_e", "tracker.y_e", "tracker.theta_e"):
        assert abs(result[error][-1]) < 1e-6, error
    ours = simulate(load_scenario(name))
    # the documented difference: one step of delay, zeros first, so not our trajectory
    assert result["tracker.omega_left"][0] != pytest.approx(ours["omega_left"][0])
    # fmpy records the outputs after each step: its row k holds the pose at t_(k+1)
    assert np.max(np.abs(result["plant.x"][-100:] - ours["x"][-100:])) < 1e-4


def test_packing_is_reproducible_and_readable_by_everyone(fmu_dir, tmp_path):
    import zipfile

    first = pack_ssp(fmu_dir, tmp_path / "a" / "AGVClosedLoop.ssp")
    second = pack_ssp(fmu_dir, tmp_path / "b" / "AGVClosedLoop.ssp")
    assert first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(first) as package:
        for entry in package.infolist():
            mode = (entry.external_attr >> 16) & 0o777
            assert mode in (0o644, 0o755) and entry.date_time == (1980, 1, 1, 0, 0, 0), entry.filename
