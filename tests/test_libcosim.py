"""libcosim (DNV's Open Simulation Platform master, PyPI libcosimpy) runs both SSP packages and the
single FMUs unchanged, for every scenario with the scenario's own parameters.

What must agree, and what differs (measured figures in the README, "SSP"):

* libcosim's fixed-step master is a Jacobi master: every FMU steps, then outputs pass on. A
  Jacobi loop over the same FMUs written here with fmpy's own FMU classes (the initial outputs
  passed on before the first step, as libcosim's initialization does; time counted as k h, as
  libcosim counts integer nanoseconds) gives libcosim's numbers: that must agree to rounding.
* The package loaded from its SSD and the same three FMUs connected one by one through
  libcosimpy's API, with the parameters set as initial values, are the same run: bit for bit.
* fmpy's SSP master is Jacobi too, but starts every connection at 0 (its first command is
  computed from zeros) and accumulates time: it differs during the transient and meets libcosim's
  trajectory once both have converged.
* Our master (agvfmu.sim.cosim) applies the command of t_k over [t_k, t_(k+1)]; a Jacobi master
  applies it one step later, which changes the transient by O(h) and not where the loop ends.
"""

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssv

# libcosimpy is in agvfmu's test extra: a missing one fails here rather than skipping
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

from agvfmu.fmi.instance import FMUInstance
from agvfmu.fmi.native.build import NATIVE_MODELS, fmu_file
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.sim.ssp import COMPONENTS, CONNECTIONS, NS, host_parameters, pack_ssp

pytestmark = pytest.mark.build

SCENARIOS = ["paper-linear", "paper-circle", "straight-line", "warehouse-route"]
RECORDED = {
    "plant": ("x", "y", "theta"),
    "tracker": ("x_e", "y_e", "theta_e", "omega_left"),
    "reference": ("x_ref",),
}
NANO = 1_000_000_000

log_output_level(CosimLogLevel.ERROR)


@pytest.fixture(scope="module", params=["pythonfmu", "native"])
def unzipped(request, fmu_dir, native_dir, tmp_path_factory):
    """A package unzipped, as a host does (libcosim loads an SSD of the folder by name)."""
    folder = tmp_path_factory.mktemp(f"ssp-{request.param}")
    if request.param == "pythonfmu":
        ssp = pack_ssp(fmu_dir, folder / "AGVClosedLoop.ssp")
    else:
        fmus = {model: native_dir / fmu_file(native, "2.0") for model, native in NATIVE_MODELS.items()}
        ssp = pack_ssp(fmu_dir, folder / "AGVClosedLoopNative.ssp", replace=fmus)
    with zipfile.ZipFile(ssp) as archive:
        archive.extractall(folder / "package")
    return ssp, folder / "package"


def _record(execution, stop_time, step):
    """Run ``execution`` to ``stop_time``; every RECORDED variable after every step (row k: t = (k + 1) h).

    (libcosimpy's sample reader drops as many samples as it finds step numbers 0, so step 0,
    the initial values, cannot be read through it: the rows start after the first step.)
    """
    infos = {info.name.decode(): info.index for info in execution.slave_infos()}
    observer = CosimObserver.create_time_series(buffer_size=int(round(stop_time / step)) + 10)
    execution.add_observer(observer)
    references = {}
    for component, names in RECORDED.items():
        index = infos[component]
        variables = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        for name in names:
            references[component, name] = (index, variables[name])
            observer.start_time_series(index, variables[name], CosimVariableType.REAL)
    assert execution.simulate_until(int(round(stop_time * NANO)))
    steps = int(round(stop_time / step))
    result = {}
    for key, (index, vr) in references.items():
        times, numbers, values = observer.time_series_real_samples(index, vr, 1, steps)
        assert numbers == list(range(1, steps + 1))
        result[key] = np.array(values)
        result["time"] = np.array(times) / NANO
    return result


def _from_ssd(package: Path, name: str):
    return CosimExecution.from_ssp_file(str(package / f"{name}.ssd"))


def _jacobi(fmus: dict[str, Path], scenario, steps: int) -> dict[tuple[str, str], np.ndarray]:
    """A Jacobi loop over the FMUs through fmpy: what libcosim's fixed-step master does."""
    values = host_parameters(scenario)
    instances = {c: FMUInstance(fmus[model]) for c, model in COMPONENTS.items()}
    try:
        for component, model in COMPONENTS.items():
            instances[component].setup(values[model])

        def transfer():
            outputs = {
                (start, out): instances[start].fmu.getReal(instances[start].refs((out,)))[0]
                for start, out, _, _ in CONNECTIONS
            }
            for start, out, end, into in CONNECTIONS:
                instances[end].fmu.setReal(instances[end].refs((into,)), [outputs[start, out]])

        def sample():
            return {
                (c, n): instances[c].fmu.getReal(instances[c].refs((n,)))[0]
                for c, names in RECORDED.items()
                for n in names
            }

        # libcosim's initialization passes values on until they settle: twice reaches the
        # tracker's command for the initial reference and pose (its outputs follow its inputs)
        transfer()
        transfer()
        rows = []
        step_ns = int(round(scenario.step * NANO))  # libcosim's time: integer nanoseconds
        for k in range(steps):
            for component in COMPONENTS:
                instances[component].fmu.doStep(k * step_ns * 1e-9, step_ns * 1e-9)
            rows.append(sample())
            transfer()
    finally:
        for instance in instances.values():
            instance.close()
    return {key: np.array([row[key] for row in rows]) for key in rows[0]}


@pytest.mark.parametrize("name", SCENARIOS)
def test_libcosim_runs_each_scenarios_ssd_as_a_jacobi_master_over_the_same_fmus(unzipped, name):
    _, package = unzipped
    scenario = load_scenario(name)
    ours = _record(_from_ssd(package, name), scenario.stop_time, scenario.step)
    steps = int(round(scenario.stop_time / scenario.step))
    np.testing.assert_allclose(ours["time"], np.arange(1, steps + 1) * scenario.step, rtol=0, atol=1e-12)
    fmus = {
        model: package / "resources" / Path(source).name for model, source in _sources(package, name).items()
    }
    jacobi = _jacobi(fmus, scenario, steps)
    for (
        key,
        values,
    ) in jacobi.items():  # to rounding (measured: 0 on three scenarios, 2.5e-13 relative on the route)
        np.testing.assert_allclose(ours[key], values, rtol=1e-12, atol=1e-12, err_msg=str(key))
    # the scenario's own parameters reached the FMUs: its reference, its start (one step on)
    expected = simulate(scenario)
    np.testing.assert_allclose(ours["reference", "x_ref"], expected["x_ref"][1:], rtol=0, atol=1e-12)
    assert abs(ours["plant", "x"][0] - expected["x"][1]) < 0.05
    # and the loop tracked it: the errors at the end are our master's, to the Jacobi master's delay
    for error in ("x_e", "y_e", "theta_e"):
        assert abs(ours["tracker", error][-1] - expected[error][-1]) < 1e-3, error


def _sources(package: Path, name: str) -> dict[str, str]:
    root = ET.parse(package / f"{name}.ssd").getroot()
    return {
        COMPONENTS[c.get("name")]: c.get("source")
        for c in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS)
    }


def test_the_package_itself_runs_its_default_scenario(unzipped):
    """libcosim given the .ssp file (SystemStructure.ssd inside): the paper circle, its start pose."""
    ssp, package = unzipped
    scenario = load_scenario("paper-circle")
    from_file = _record(CosimExecution.from_ssp_file(str(ssp)), 2.0, scenario.step)
    from_ssd = _record(_from_ssd(package, "paper-circle"), 2.0, scenario.step)
    for key in from_ssd:
        np.testing.assert_array_equal(from_file[key], from_ssd[key])
    assert abs(from_file["plant", "x"][0] - 0.5) < 0.05 and abs(from_file["plant", "y"][0] - 0.3) < 0.05


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_single_fmus_connected_through_libcosimpy_are_the_packages_run(unzipped, name):
    _, package = unzipped
    scenario = load_scenario(name)
    stop = min(scenario.stop_time, 5.0)
    execution = CosimExecution.from_step_size(step_size=int(round(scenario.step * NANO)))
    values = host_parameters(scenario)
    index = {}
    for component, source in ((c, _sources(package, name)[m]) for c, m in COMPONENTS.items()):
        index[component] = execution.add_local_slave(CosimLocalSlave(str(package / source), component))
    references = {
        c: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for c, i in index.items()
    }
    for component, model in COMPONENTS.items():
        for key, value in values[model].items():
            vr = references[component][key]
            if isinstance(value, int):
                assert execution.integer_initial_value(index[component], vr, value)
            else:
                assert execution.real_initial_value(index[component], vr, float(value))
    for start, out, end, into in CONNECTIONS:
        connected = execution.connect_real_variables(
            index[start], references[start][out], index[end], references[end][into]
        )
        assert connected == 0  # libcosimc's success (this call returns its status, not a bool)
    by_hand = _record(execution, stop, scenario.step)
    from_package = _record(_from_ssd(package, name), stop, scenario.step)
    for key in from_package:
        np.testing.assert_array_equal(by_hand[key], from_package[key], err_msg=str(key))


@pytest.mark.parametrize("name", SCENARIOS)
def test_libcosim_and_fmpys_ssp_master_meet_once_the_loop_has_converged(unzipped, name):
    ssp, package = unzipped
    scenario = load_scenario(name)
    ours = _record(_from_ssd(package, name), scenario.stop_time, scenario.step)
    fmpy = simulate_ssp(
        str(ssp), stop_time=scenario.stop_time, step_size=scenario.step,
        parameter_set=read_ssv(str(ssp), resource=f"resources/{name}.ssv"),
    )  # fmt: skip
    n = min(len(fmpy), len(ours["time"]))  # both rows k: after step k + 1; fmpy may stop a step early
    # the reference is a function of time: the same (to fmpy's accumulated time)
    np.testing.assert_allclose(fmpy["reference.x_ref"][:n], ours["reference", "x_ref"][:n], atol=1e-9)
    # the first commands differ: fmpy computes its first from connections that start at 0
    assert fmpy["tracker.omega_left"][0] != ours["tracker", "omega_left"][0]
    # once converged the two masters' loops coincide
    for variable in ("x", "y"):
        difference = np.abs(fmpy[f"plant.{variable}"][n - 100 : n] - ours["plant", variable][n - 100 : n])
        assert difference.max() < 1e-4, (name, variable, difference.max())
