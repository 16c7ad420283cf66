"""The whole closed loop native: AGVPlantNative and AGVReferenceNative beside the native tracker.

Against the pythonfmu twins (every scenario's loop bit for bit), the core (routes of any
syntax the grammar takes, the dead-time plant), the FMI state machine (illegal call sequences
on all six FMUs), the noise generator (distribution, determinism), non-finite outputs, FMU
state completeness, reproducible archives and a rebuild from each FMU's own sources/.
"""

import math
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from agvfmu.core import DiffDrivePlant, PlantOptions, Vehicle, make_reference
from agvfmu.fmi.instance import FMUInstance
from agvfmu.fmi.interface import INTERFACES
from agvfmu.fmi.native.build import NATIVE_FMUS, NATIVE_MODELS, VERSIONS, build_native_fmu, fmu_file
from agvfmu.sim.cosim import ClosedLoop, cosimulate
from agvfmu.sim.scenarios import list_scenarios, load_scenario

OK, DISCARD, ERROR = 0, 2, 3
PLANT_OUT = ("x", "y", "theta", "v", "omega")
REFERENCE_OUT = INTERFACES["AGVReference"].outputs


def _native(native_dir, version):
    return {name: native_dir / fmu_file(native, version) for name, native in NATIVE_MODELS.items()}


def _dynamic_plant():
    """warehouse-route with dead time, lag and acceleration limit: the plant's whole schedule."""
    return load_scenario("warehouse-route").replace(
        plant={"dead_time": 0.13, "wheel_lag": 0.2, "wheel_accel_max": 40.0, "v0": 0.3, "omega0": 0.4},
        tracker={"wheel_speed_max": 12.0},
    )


SCENARIOS = {name: (lambda name=name: load_scenario(name)) for name in list_scenarios()}
SCENARIOS["warehouse-route+dead-time+lag+accel"] = _dynamic_plant


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_the_all_native_loop_is_the_pythonfmu_loop(fmu_dir, native_dir, version, name):
    scenario = SCENARIOS[name]()
    python = cosimulate(scenario, fmu_dir)
    native = cosimulate(scenario, fmus=_native(native_dir, version))
    assert native.data.shape == python.data.shape
    np.testing.assert_allclose(native.data, python.data, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(native.saturated, python.saturated)


def test_all_six_validate_and_have_their_twins_variables(fmu_dir, native_dir):
    assert sorted(p.name for p in native_dir.glob("*.fmu")) == sorted(NATIVE_FMUS.values())
    for (native, version), name in NATIVE_FMUS.items():
        path = native_dir / name
        assert validate_fmu(str(path)) == [], name
        md = read_model_description(str(path), validate=True, validate_model_structure=True)
        twin = read_model_description(str(fmu_dir / f"{native.removesuffix('Native')}.fmu"))
        ours = {v.name: v for v in md.modelVariables if v.name != "time"}
        if version == "3.0":  # time first, value reference 0, as in the Reference FMUs
            assert (md.modelVariables[0].name, md.modelVariables[0].valueReference) == ("time", 0)
        arrays = set()
        for v in twin.modelVariables:
            array = INTERFACES[twin.modelName][v.name].array
            if (
                version == "3.0" and array is not None
            ):  # FMI 3.0: one array, its first element's value reference
                o = ours[array]
                assert [int(d.start) for d in o.dimensions] == [16] and o.causality == v.causality, (
                    name,
                    v.name,
                )
                assert o.valueReference == INTERFACES[twin.modelName].value_reference(f"{array}_1")
                arrays.add(array)
                continue
            o = ours.pop(v.name)
            assert (o.causality, o.variability, o.unit, o.valueReference, o.description) == (
                v.causality, v.variability, v.unit, v.valueReference, v.description,
            ), (name, v.name)  # fmt: skip
            assert (o.min, o.max) == (v.min, v.max) and str(o.start) == str(v.start), (name, v.name)
        assert set(ours) == arrays
        if version == "2.0":
            deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
            assert deps == {u.variable.name: sorted(d.name for d in u.dependencies) for u in twin.outputs}


def test_archives_are_reproducible_readable_by_all_and_carry_their_build(native_dir, tmp_path):
    for (native, version), name in NATIVE_FMUS.items():
        again = build_native_fmu(native, version, tmp_path, platforms="host")
        assert again.read_bytes() == (native_dir / name).read_bytes(), name
        with zipfile.ZipFile(again) as z:
            infos = z.infolist()
            for info in infos:
                mode = info.external_attr >> 16
                assert mode == (0o40755 if info.is_dir() else 0o100644), (name, info.filename, oct(mode))
                assert info.date_time == (1980, 1, 1, 0, 0, 0)
            binary = next(i for i in infos if i.filename.startswith("binaries/") and not i.is_dir())
            data = z.read(binary)
        assert b"/tmp" not in data and b"agvfmu_native_" not in data
        (tmp_path / "binary.so").write_bytes(data)
        needed = subprocess.run(
            ["readelf", "-d", str(tmp_path / "binary.so")], capture_output=True, text=True
        )
        assert "libm.so" in needed.stdout, name  # the FMU's own binary loads in a host without libm
        if version == "3.0":
            with zipfile.ZipFile(again) as z:
                build = z.read("sources/buildDescription.xml").decode()
            assert '<Library name="m"' in build and "agv_instance.c" in build


# -- the FMI state machine: illegal call sequences --------------------------------------------


def _instantiated(path):
    instance = FMUInstance(path)
    instance.fmu.instantiate(callbacks=instance._callbacks, loggingOn=True)
    instance._instantiated = True
    return instance


def _refused(instance, call, *args, words=()):
    before = len(instance.messages)
    with pytest.raises(FMICallException) as caught:
        getattr(instance.fmu, call)(*args)
    assert caught.value.status == ERROR, call
    said = " ".join(instance.messages[before:])
    assert said and all(w in said for w in words), (call, instance.messages[before:])


def _initialize(instance):
    instance.fmu.setupExperiment(None, 0.0)
    instance.fmu.enterInitializationMode()
    instance.fmu.exitInitializationMode()


FIXED = {"AGVTracker": "k1", "AGVPlant": "wheel_radius", "AGVReference": "v_ref0"}


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", list(NATIVE_MODELS))
def test_illegal_call_sequences_are_errors_naming_the_call_and_the_state(native_dir, model, version):
    path = _native(native_dir, version)[model]
    prefix = "fmi2" if version == "2.0" else "fmi3"
    step_state = "stepComplete" if version == "2.0" else "stepMode"
    output = INTERFACES[model].outputs[0]
    with _instantiated(path) as fmu:
        vr = fmu.refs((output,))
        _refused(fmu, "doStep", 0.0, 0.01, words=(f"{prefix}DoStep", "instantiated"))
    with _instantiated(path) as fmu:
        if version == "2.0":  # FMI 2.0 allows no value to be read before initialization mode
            _refused(fmu, "getReal", vr, words=("fmi2GetReal", "instantiated"))
        else:  # FMI 3.0 does, as the Reference FMUs have it
            assert len(fmu.fmu.getReal(vr)) == 1
            _refused(fmu, "doStep", 0.0, 0.01, words=("fmi3DoStep", "instantiated"))
        _refused(fmu, "doStep", 0.0, 0.01, words=("state error",))  # after an error: nothing but reset
        fmu.fmu.reset()
        _initialize(fmu)
        fmu.fmu.doStep(0.0, 0.01)  # reset made it whole again
    with _instantiated(path) as fmu:
        _initialize(fmu)
        fixed = FIXED[model]
        _refused(fmu, "setReal", fmu.refs((fixed,)), [1.0], words=(f"parameter {fixed} is fixed",))
        _refused(fmu, "exitInitializationMode", words=("ExitInitializationMode", "state error"))
    with _instantiated(path) as fmu:
        _initialize(fmu)
        _refused(fmu, "enterInitializationMode", words=("EnterInitializationMode", step_state))
    with _instantiated(path) as fmu:
        _initialize(fmu)
        fmu.fmu.doStep(0.0, 0.01)
        fmu.fmu.terminate()
        assert len(fmu.fmu.getReal(vr)) == 1  # values can still be read
        _refused(fmu, "doStep", 0.01, 0.01, words=(f"{prefix}DoStep", "terminated"))
        _refused(fmu, "terminate", words=(f"{prefix}Terminate", "state error"))
    with _instantiated(path) as fmu:
        _initialize(fmu)
        _refused(fmu, "setReal", vr, [1.0], words=(f"{output} is an output",))


@pytest.mark.parametrize("version", VERSIONS)
def test_inputs_are_settable_in_step_mode_and_a_discarded_plant_step_can_be_retried(native_dir, version):
    with FMUInstance(_native(native_dir, version)["AGVPlant"]) as plant:
        plant.setup({"x0": 2.0})
        wheels, pose = plant.refs(("omega_left", "omega_right")), plant.refs(("x", "y", "theta"))
        plant.fmu.setReal(wheels, [math.nan, 1.0])
        with pytest.raises(FMICallException) as caught:
            plant.fmu.doStep(0.0, 0.01)
        assert caught.value.status == DISCARD and any("omega_left = nan" in m for m in plant.messages)
        assert plant.fmu.getReal(pose) == [2.0, 0.0, 0.0]
        plant.fmu.setReal(wheels, [1.0, 1.0])
        plant.fmu.doStep(0.0, 0.01)
        assert plant.fmu.getReal(pose)[0] == 2.0 + 0.001


# -- faults: invalid parameters, non-finite outputs ---------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize(
    "model, parameters, words",
    [
        ("AGVPlant", {"wheel_radius": -0.1}, "wheel_radius must be > 0"),
        ("AGVPlant", {"dead_time": -0.2}, "dead_time must be >= 0"),
        ("AGVPlant", {"internal_step": 0.0}, "internal_step must be > 0"),
        ("AGVPlant", {"x0": math.inf}, "x0 must be finite"),
        ("AGVPlant", {"noise_seed": -3}, "noise_seed must be >= 0"),
        ("AGVReference", {"route": "line -3"}, "Line.length must be > 0"),
        ("AGVReference", {"route": "line 5", "ramp_time": -1.0}, "ramp_time must be >= 0"),
        ("AGVReference", {"route": "line 0.1", "ramp_time": 2.0}, "shorter than its two ramps"),
        ("AGVReference", {"route": "line 2; arc 1"}, "expected 'line LENGTH' or 'arc RADIUS ANGLE_DEG'"),
        ("AGVReference", {"route": "line 1__0"}, "numbers expected"),
        ("AGVReference", {"route": " ; ;"}, "has no segments"),
        ("AGVReference", {"route": "arc 1 0"}, "Arc.angle must not be 0"),
        ("AGVReference", {"route": "line 4", "v_ref0": 0.0}, "v_ref0"),
        ("AGVReference", {"omega_ref0": math.nan}, "omega_ref0 must be finite"),
    ],
)
def test_invalid_parameters_are_errors_at_exit_initialization(native_dir, model, parameters, words, version):
    with FMUInstance(_native(native_dir, version)[model]) as fmu:
        with pytest.raises(Exception, match=r"exitInitializationMode failed \(error\)") as caught:
            fmu.setup(parameters)
        assert words in str(caught.value)
        with pytest.raises(FMICallException) as step:
            fmu.fmu.doStep(0.0, 0.01)
        assert step.value.status == ERROR


@pytest.mark.parametrize("version", VERSIONS)
def test_a_non_finite_output_is_never_ok(native_dir, version):
    paths = _native(native_dir, version)
    with FMUInstance(paths["AGVPlant"]) as plant:
        plant.setup({})
        plant.fmu.setReal(plant.refs(("omega_left", "omega_right")), [1e308, 1e308])
        with pytest.raises(FMICallException) as caught:
            plant.fmu.doStep(0.0, 0.01)
        assert caught.value.status == DISCARD and any("output x would be inf" in m for m in plant.messages)
        assert plant.fmu.getReal(plant.refs(PLANT_OUT)) == [0.0] * 5  # undone
    with FMUInstance(paths["AGVReference"]) as reference:
        reference.setup({"v_ref0": 1e308})
        with pytest.raises(FMICallException) as caught:
            reference.fmu.doStep(0.0, 10.0)
        assert caught.value.status == DISCARD and any("x_ref would be inf" in m for m in reference.messages)
        reference.fmu.doStep(0.0, 0.5)  # the time stayed at 0
    with FMUInstance(paths["AGVTracker"]) as tracker:
        tracker.setup({"k3": 1e300})
        inputs = [1.0, 1.0, 0.5, 1e10, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0]
        tracker.fmu.setReal(tracker.refs(INTERFACES["AGVTracker"].inputs), inputs)
        assert tracker.fmu.getReal(tracker.refs(("omega_left", "omega_right"))) == [0.0, 0.0]
        with pytest.raises(FMICallException) as caught:
            tracker.fmu.doStep(0.0, 0.01)
        assert caught.value.status == DISCARD and any("non-finite" in m for m in tracker.messages)


# -- the reference against the core, on routes of every syntax --------------------------------

ROUTES = [
    "", "line 4", "LINE 1_0.5 ; Arc 1e0 +90;;line .5", "arc 2 -400; line 3.", " line 1e-1;arc 0.3 1e-300 ;line 7 ",
    "line 4; arc 1 90; line 1; arc 1 90; line 4; arc 0.8 -90; line 2", "arc 1 360; arc 1 -360",
    "; ".join(["line 0.1"] * 10),  # math.fsum gives 1.0, the running sum 0.9999999999999999
]  # fmt: skip


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("route", ROUTES)
def test_the_reference_is_the_cores_at_every_instant(native_dir, version, route):
    parameters = {"x_ref0": 0.3, "y_ref0": -1.2, "theta_ref0": 2.0, "v_ref0": 0.4, "omega_ref0": 0.3}
    ramp = 1.5 if route.strip() else -1.0  # a constant-curvature reference ignores ramp_time
    expected = make_reference(*parameters.values(), route=route, ramp_time=ramp)
    rng = np.random.default_rng(len(route))
    steps = rng.uniform(1e-4, 0.6, 120)
    with FMUInstance(_native(native_dir, version)["AGVReference"]) as fmu:
        fmu.setup({**parameters, "route": route, "ramp_time": ramp}, start_time=-0.5)
        vr = fmu.refs(REFERENCE_OUT)
        t = -0.5
        assert fmu.fmu.getReal(vr) == list(expected.sample(t))
        for h in steps:
            fmu.fmu.doStep(t, h)
            t += h
            assert fmu.fmu.getReal(vr) == list(expected.sample(t)), t


# -- the plant: dead time against the core, noise ---------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
def test_the_plant_is_the_core_plant_with_variable_steps_and_commands(native_dir, version):
    options = {"dead_time": 0.137, "wheel_lag": 0.09, "wheel_accel_max": 25.0, "wheel_speed_max": 9.0,
               "v0": 0.2, "omega0": -0.3, "internal_step": 0.004}  # fmt: skip
    core = DiffDrivePlant(0.5, 0.1, 1.0, Vehicle(0.08, 0.45), PlantOptions(**options))
    rng = np.random.default_rng(4)
    with FMUInstance(_native(native_dir, version)["AGVPlant"]) as plant:
        plant.setup(
            {**options, "x0": 0.5, "y0": 0.1, "theta0": 1.0, "wheel_radius": 0.08, "track_width": 0.45}
        )
        wheels, out = plant.refs(("omega_left", "omega_right")), plant.refs(PLANT_OUT)
        t = 0.0
        for _ in range(400):
            h, left, right = float(rng.uniform(0.001, 0.05)), *rng.uniform(-15, 15, 2).tolist()
            plant.fmu.setReal(wheels, [left, right])
            plant.fmu.doStep(t, h)
            core.step(t, h, left, right)
            t += h
            assert plant.fmu.getReal(out) == [*core.measured_pose, *core.velocity]


def _noise(path, seed, n=20_000, std=(0.01, 0.002)):
    """The noise the plant adds: its wheels stand still, so measured minus true pose is the noise."""
    with FMUInstance(path) as plant:
        plant.setup(
            {"x0": 1.0, "noise_position_std": std[0], "noise_heading_std": std[1], "noise_seed": seed}
        )
        vr = plant.refs(("x", "y", "theta"))
        rows = [plant.fmu.getReal(vr)]
        for k in range(n - 1):
            plant.fmu.doStep(k * 0.01, 0.01)
            rows.append(plant.fmu.getReal(vr))
    return np.array(rows) - [1.0, 0.0, 0.0]


@pytest.mark.parametrize("version", VERSIONS)
def test_the_noise_is_gaussian_with_the_declared_std_and_deterministic_for_a_seed(native_dir, version):
    path = _native(native_dir, version)["AGVPlant"]
    noise = _noise(path, 7)
    n = len(noise)
    for column, std in zip(noise.T, (0.01, 0.01, 0.002), strict=True):
        assert abs(column.mean()) < 4 * std / math.sqrt(n)  # 4 standard errors
        assert abs(column.std() / std - 1.0) < 4 / math.sqrt(2 * n)
        inside = np.mean(np.abs(column) < std)  # a normal distribution's 68.27 % within one sigma
        assert abs(inside - 0.6827) < 4 * math.sqrt(0.6827 * 0.3173 / n)
        assert abs(np.mean(column**4) / std**4 - 3.0) < 0.15  # kurtosis of a normal distribution
    assert abs(np.corrcoef(noise[:-1, 0], noise[1:, 0])[0, 1]) < 4 / math.sqrt(n)  # successive samples
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 4 / math.sqrt(n)  # x and y
    np.testing.assert_array_equal(_noise(path, 7, 500), noise[:500])  # the same seed, the same noise
    assert not np.array_equal(_noise(path, 8, 500), noise[:500])


def _rich():
    return _dynamic_plant().replace(
        plant={"noise_position_std": 0.002, "noise_heading_std": 0.002, "noise_seed": 11}
    )


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("serialize", [False, True])
def test_the_fmu_state_of_the_all_native_loop_is_complete(native_dir, version, serialize):
    """Noise generator, dead-time queue, wheels, route: a restored loop repeats itself exactly."""
    with ClosedLoop(_rich(), fmus=_native(native_dir, version)) as loop:
        loop.run(300)
        state = loop.get_state()
        blobs = loop.serialize_state(state) if serialize else None
        first, _ = loop.run(700)
        loop.run(900)  # on, so a stale queue or generator would show
        if blobs is not None:
            state = loop.deserialize_state(blobs)
        loop.set_state(state)
        again, _ = loop.run(700)
    assert np.array_equal(np.array(first), np.array(again)) and len(first) == 401


# -- the all-native SSP package -------------------------------------------------------------------


@pytest.fixture(scope="module")
def ssp_packages(fmu_dir, native_dir, tmp_path_factory):
    """The pythonfmu package and the all-native one (FMI 2.0), packed from the same sources."""
    from agvfmu.sim.ssp import pack_ssp

    folder = tmp_path_factory.mktemp("ssp")
    native = pack_ssp(fmu_dir, folder / "AGVClosedLoopNative.ssp", replace=_native(native_dir, "2.0"))
    return pack_ssp(fmu_dir, folder / "AGVClosedLoop.ssp"), native


@pytest.mark.parametrize("name", ["paper-circle", "paper-linear"])
def test_the_all_native_ssp_package_in_agvfmus_master_and_in_fmpys(ssp_packages, name, tmp_path):
    """Through agvfmu's master: ``simulate`` to 1e-9. Through fmpy's SSP master (Jacobi, no
    String parameters: the route stays at its default), as tests/test_ssp.py runs the pythonfmu
    package: the errors converge, the pose follows ours but one step late, and the two packages
    give the same run to 1e-9."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd, read_ssv

    from agvfmu.sim.simulation import simulate
    from agvfmu.sim.ssp import read_ssp_scenario

    pythonfmu, native = ssp_packages
    read_ssd(str(native), validate=True)
    scenario, fmus = read_ssp_scenario(native, name, tmp_path / "unzipped")
    assert {model: path.name for model, path in fmus.items()} == {
        "AGVReference": "AGVReferenceNative.fmu", "AGVTracker": "AGVTrackerNative.fmu",
        "AGVPlant": "AGVPlantNative.fmu",
    }  # fmt: skip
    ours = simulate(scenario)
    np.testing.assert_allclose(cosimulate(scenario, fmus=fmus).data, ours.data, rtol=0, atol=1e-9)

    runs = {}
    for label, package in (("pythonfmu", pythonfmu), ("native", native)):
        parameters = read_ssv(str(package), resource=f"resources/{name}.ssv")
        parameters.parameters = [p for p in parameters.parameters if p.type != "String"]
        runs[label] = simulate_ssp(str(package), stop_time=20.0, step_size=0.01, parameter_set=parameters)
    result = runs["native"]
    for error in ("tracker.x_e", "tracker.y_e", "tracker.theta_e"):
        assert abs(result[error][-1]) < 1e-6, error
    assert result["tracker.omega_left"][0] != pytest.approx(ours["omega_left"][0])  # Jacobi: a step late
    assert np.max(np.abs(result["plant.x"][-100:] - ours["x"][-100:])) < 1e-4
    assert result.dtype.names == runs["pythonfmu"].dtype.names and len(result) == len(runs["pythonfmu"])
    for column in result.dtype.names:
        np.testing.assert_allclose(
            result[column], runs["pythonfmu"][column], rtol=0, atol=1e-9, err_msg=column
        )


# -- the sources build as they are -------------------------------------------------------------


@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy's build_platform_binary needs cmake")
@pytest.mark.parametrize("version", VERSIONS)
def test_each_fmu_rebuilt_from_its_own_sources_by_fmpy_runs_the_loop(native_dir, tmp_path, version):
    """fmpy's compile step (CMake and the system's C compiler) on each FMU's sources/, with what
    the FMU's documentation says a tool must pass; the rebuilt binaries link libm themselves
    (they run the loop in a C host that has no libm, with an empty environment) and in fmpy."""
    from fmpy.build import build_platform_binary

    from agvfmu.fmi.toolchain import HOST_PLATFORM
    from agvfmu.sim.simulation import COLUMNS
    from agvfmu.tools.bench.native import LOOP_RECORDED, compile_loop_host, loop_host_config, run_loop_host

    options = {"CMAKE_C_STANDARD_LIBRARIES": "-lm"}
    fmus, binaries = {}, {}
    for model, path in _native(native_dir, version).items():
        unzipped = Path(extract(str(path), unzipdir=str(tmp_path / path.stem)))
        documentation = (unzipped / "documentation" / "index.html").read_text()
        assert f"cmake_options={options}" in documentation and "<code>-lm</code>" in documentation
        shutil.rmtree(unzipped / "binaries")
        build = tmp_path / f"build-{path.stem}"
        build.mkdir()
        build_platform_binary(unzipped, build_dir=build, cmake_options=dict(options))  # fmpy adds to it
        (binary,) = (unzipped / "binaries").glob("*/*.so")
        assert binary.parent.name == HOST_PLATFORM[version]
        needed = subprocess.run(["readelf", "-d", str(binary)], capture_output=True, text=True).stdout
        assert "[libm.so.6]" in needed, model
        binaries[model] = binary
        rebuilt = tmp_path / path.name
        shutil.make_archive(str(rebuilt.with_suffix("")), "zip", unzipped)
        rebuilt.with_suffix(".zip").rename(rebuilt)
        fmus[model] = rebuilt
    scenario = _dynamic_plant()
    expected = cosimulate(scenario, fmus=_native(native_dir, version), stop_time=3.0)
    np.testing.assert_array_equal(cosimulate(scenario, fmus=fmus, stop_time=3.0).data, expected.data)
    host = compile_loop_host(HOST_PLATFORM[version], tmp_path / "loop_host")
    needed = subprocess.run(["readelf", "-d", str(host)], capture_output=True, text=True).stdout
    assert "libm.so" not in needed  # so a rebuilt binary without libm could not load here
    steps = len(expected.data) - 1
    resources = "file:///nonexistent" if version == "2.0" else str(tmp_path)
    config = tmp_path / "loop.cfg"
    config.write_text(
        loop_host_config(fmus, binaries, scenario.fmu_parameters(), scenario.step, steps, resources=resources)
    )
    run = run_loop_host(host, config, tmp_path / "loop.csv", env={})
    columns = [COLUMNS.index(name) for name in LOOP_RECORDED[:-1]]
    np.testing.assert_allclose(run.data[:, :-1], expected.data[:, columns], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(run.data[:, -1].astype(bool), expected.saturated)


# -- the kernels are the core's code ------------------------------------------------------------


@pytest.mark.parametrize(
    "module, changed",
    [("agvfmu.core.plant", "plant"), ("agvfmu.core.trajectory", "reference")],
)
def test_the_plant_and_reference_c_follow_the_cores_functions(monkeypatch, module, changed):
    """A mutated exact-arc step where one module calls it: that model's C (and GUID) change, only."""
    import importlib

    from agvfmu.fmi.native import codegen
    from tests.test_native import _mutant

    before = codegen.generated_sources()
    target = importlib.import_module(module)
    old = "return chord * math.cos(theta + half), chord * math.sin(theta + half)"
    new = "return chord * math.sin(theta + half), chord * math.cos(theta + half)"
    monkeypatch.setattr(target, "arc_displacement", _mutant(target.arc_displacement, old, new))
    after = codegen.generated_sources()
    assert {p.name for p in before if before[p] != after[p]} == {
        f"agv_{changed}_equations.h",
        f"agv_{changed}_model.h",
    }
