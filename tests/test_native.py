"""The native tracker: C generated from the one law, FMI 2.0 and 3.0, no Python on the host."""

import dataclasses
import hashlib
import inspect
import math
import re
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

import agvfmu.core.kinematics
import agvfmu.core.law
from agvfmu.core import Gains, ReferenceSample, Vehicle, track
from agvfmu.errors import CoSimulationError
from agvfmu.fmi.build import compile_c
from agvfmu.fmi.instance import FMUInstance
from agvfmu.fmi.native import codegen
from agvfmu.fmi.native.build import FMU_FILES
from agvfmu.sim.cosim import cosimulate
from agvfmu.sim.scenarios import list_scenarios, load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.sim.ssp import pack_ssp, read_ssp_scenario
from agvfmu.tools.bench.native import compile_tracker_host, run_tracker_host

INPUTS = codegen.INPUTS
REAL_OUTPUTS = codegen.OUTPUTS[:-1]
INCLUDE = Path(codegen.__file__).resolve().parents[1] / "include"


def test_generated_c_is_what_the_law_generates_now():
    for path, text in codegen.generated_sources().items():
        assert path.read_text() == text, f"{path.name} is stale: run python -m agvfmu.fmi.native.codegen"


# -- the generated equations against the Python law, compiled alone --------------------------

_HARNESS = """#include <stdio.h>
#include "agv_tracker_law.h"
/* rows of 17 doubles (inputs, parameters) in, rows of outputs out, raw */
int main(void) {{
    double row[17];
    AgvTrackerOutput out;
    while (fread(row, sizeof row[0], 17, stdin) == 17) {{
        agv_tracker_equations(row, row + 10, &out);
        const double result[] = {{{fields}, (double)out.saturated}};
        fwrite(result, sizeof result[0], sizeof result / sizeof result[0], stdout);
    }}
    return 0;
}}
"""


def _compile_law(folder, equations=None):
    """The generated C for ``equations`` (default: the core's) with the real FMI runtime around it."""
    folder.mkdir(parents=True, exist_ok=True)
    for path, text in codegen.generated_sources(equations).items():
        (folder / path.name).write_text(text)
    harness = folder / "harness.c"
    harness.write_text(_HARNESS.format(fields=", ".join(f"out.{n}" for n in REAL_OUTPUTS)))
    flags = [f"-I{folder}", f"-I{Path(codegen.__file__).parent}", "-Werror"]
    return compile_c(harness, folder / "harness", flags, "the law harness", shared=False, fmi_version="2.0")


def _run_law(binary, rows):
    done = subprocess.run(
        [str(binary)], input=np.ascontiguousarray(rows).tobytes(), capture_output=True, check=True
    )
    return np.frombuffer(done.stdout).reshape(len(rows), len(codegen.OUTPUTS))


def _python_rows(rows):
    """agvfmu.core.track on plain floats, one row at a time: what the pythonfmu tracker computes."""
    result = []
    for r in rows.tolist():
        out = track(ReferenceSample(*r[:7]), r[7], r[8], r[9], Gains(*r[10:14]), Vehicle(*r[14:17]))
        result.append([*out[:7], float(out.saturated)])
    return np.array(result)


def _law_cases(n, seed=2):
    """Inputs and parameters per row: headings far outside (-pi, pi], a quarter without a limit."""
    rng = np.random.default_rng(seed)
    u = rng.uniform
    rows = np.column_stack(
        [u(-5, 5, n), u(-5, 5, n), u(-20, 20, n), u(-2, 2, n), u(-2, 2, n), u(-1, 1, n), u(-1, 1, n),
         u(-5, 5, n), u(-5, 5, n), u(-20, 20, n),
         u(0.1, 5, n), u(0.1, 5, n), u(1, 30, n), u(0.5, 8, n), u(0.03, 0.3, n), u(0.2, 1.0, n),
         np.where(rng.random(n) < 0.25, 0.0, u(1, 60, n))]
    )  # fmt: skip
    # headings on the wrap's edges: exactly -pi (maps to +pi), +pi, multiples of 2 pi
    edges = [-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 0.0, -1e-300, 40 * math.pi]
    rows[: len(edges), 9] = edges
    rows[len(edges) : 2 * len(edges), 2] = edges
    rows[-1, [2, 9]] = -math.pi, 0.0
    return rows


@pytest.fixture(scope="module")
def law_binary(tmp_path_factory):
    return _compile_law(tmp_path_factory.mktemp("law"))


def test_the_generated_c_computes_the_python_law_bit_for_bit(law_binary):
    rows = _law_cases(20_000)
    got, expected = _run_law(law_binary, rows), _python_rows(rows)
    for i, name in enumerate(codegen.OUTPUTS):
        np.testing.assert_array_equal(got[:, i], expected[:, i], err_msg=name)
    saturated, unlimited = expected[:, -1].astype(bool), rows[:, -1] == 0.0
    assert 0 < saturated.sum() < (~unlimited).sum() and not saturated[unlimited].any()  # both branches
    assert (np.abs(rows[:, 9]) > math.pi).mean() > 0.5 and np.all(np.abs(got[:, 6]) <= math.pi)  # the wrap
    assert got[-1, 6] == math.pi  # theta_ref - theta = -pi exactly maps to +pi


def _mutant(function, old, new):
    """A copy of ``function`` with ``old`` replaced by ``new`` in its source, in its own module's scope."""
    source = textwrap.dedent(inspect.getsource(function))
    assert source.count(old) == 1, f"{old!r} is not in {function.__name__} once"
    scope = dict(function.__globals__)
    exec(compile(source.replace(old, new), f"<mutant of {function.__name__}>", "exec"), scope)
    return scope[function.__name__]


MUTANTS = {
    # field of TrackerEquations, module the core calls it from, source edit
    "dy_e sign": ("law", agvfmu.core.law, "law_equations", "dy_e = v_r * sin_e - omega", "dy_e = v_r * sin_e + omega"),
    "k4 term sign": ("law", agvfmu.core.law, "law_equations", "y_e * half_c + k4 * half_s", "y_e * half_c - k4 * half_s"),
    "rotation sign": ("error", agvfmu.core.law, "error_equations", "c * dy - s * dx", "c * dy + s * dx"),
    "half track": ("wheels", agvfmu.core.law, "wheel_speeds", "0.5 * omega * vehicle", "omega * vehicle"),
    "limit test": ("saturation", agvfmu.core.kinematics, "saturation_equations", "(peak > limit)", "(peak < limit)"),
}  # fmt: skip


@pytest.mark.parametrize("mutant", list(MUTANTS))
def test_a_mutated_core_function_gives_c_that_follows_it_and_not_the_law(tmp_path, monkeypatch, mutant):
    """The generator reads the core's functions: change one and the C changes with it, exactly."""
    field, module, name, old, new = MUTANTS[mutant]
    function = _mutant(getattr(module, name), old, new)
    rows = _law_cases(2000, seed=9)
    got = _run_law(_compile_law(tmp_path, codegen.TrackerEquations(**{field: function})), rows)
    law = _python_rows(rows)
    differs = np.any(got != law, axis=1)
    assert differs.mean() > 0.2, f"the mutant {mutant!r} was not seen in the C"
    monkeypatch.setattr(module, name, function)  # the Python law with the same mutation
    np.testing.assert_array_equal(got, _python_rows(rows))


def test_the_guid_follows_the_interface_and_the_equations():
    core = codegen.guid()
    assert codegen.guid(codegen.trace_tracker()) == core
    assert re.fullmatch(r"\{[0-9a-f-]{36}\}", core) and f'"{core}"' in codegen.MODEL_HEADER.read_text()
    _, module, name, old, new = MUTANTS["dy_e sign"]
    mutated = codegen.trace_tracker(codegen.TrackerEquations(law=_mutant(getattr(module, name), old, new)))
    assert codegen.guid(mutated) != core
    variables = codegen.tracker_variables()
    k1 = variables.index(next(v for v in variables if v.name == "k1"))
    for change in ({"start": 2.5}, {"description": "another gain"}, {"min": None}):
        other = variables[:k1] + (dataclasses.replace(variables[k1], **change),) + variables[k1 + 1 :]
        assert codegen.guid(variables=other) != core, change


def test_the_tracer_refuses_what_it_cannot_trace():
    def branching(omega_left, omega_right, limit, absolute, maximum, select):
        scale = limit / maximum(absolute(omega_left), absolute(omega_right))
        if scale < 1.0:  # an if on a traced value would silently keep one branch
            return omega_left * scale, omega_right * scale, True
        return omega_left, omega_right, False

    with pytest.raises(TypeError, match="no truth value"):
        codegen.trace_tracker(codegen.TrackerEquations(saturation=branching))
    builtin_max = _mutant(agvfmu.core.kinematics.saturation_equations, "peak = maximum(", "peak = max(")
    with pytest.raises(TypeError, match="no truth value"):
        codegen.trace_tracker(codegen.TrackerEquations(saturation=builtin_max))


def test_generating_the_c_needs_no_computer_algebra_and_no_fmpy():
    script = (
        "import sys; from agvfmu.fmi.native import codegen; codegen.generated_sources(); "
        "print(sorted(m for m in ('sympy', 'fmpy') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_the_vendored_fmi_headers_are_the_ones_the_readme_names():
    readme = (INCLUDE / "README.md").read_text()
    listed = dict(re.findall(r"`(fmi[23]/fmi\w+\.h)`[^\n]*`([0-9a-f]{64})`", readme))
    assert sorted(listed) == sorted(str(p.relative_to(INCLUDE)) for p in INCLUDE.glob("fmi*/*.h"))
    for name, digest in listed.items():
        assert hashlib.sha256((INCLUDE / name).read_bytes()).hexdigest() == digest, name
    assert "BSD 2-Clause" in (INCLUDE / "LICENSE.txt").read_text()
    assert 'return agv_unsupported(instance, "fmi3GetFloat32");' in codegen.FMI3_STUBS.read_text()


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
    layer = "fmi2.c" if version == "2.0" else "fmi3.c"
    assert {
        f"sources/{layer}",
        "sources/agv_instance.c",
        "sources/tracker_model.c",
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


def _python(inputs, parameters):
    """The Python law on each row of inputs with the FMU's parameters (defaults: the declared starts)."""
    values = {**codegen.TRACKER.parameter_starts(), **parameters}
    return _python_rows(
        np.column_stack([inputs] + [np.full(len(inputs), values[n]) for n in codegen.PARAMETERS])
    )


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_native_and_python_agree_on_ten_thousand_random_inputs(native_dir, version):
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
    expected = _python(inputs, parameters)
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
        np.testing.assert_array_equal(got[:, i], expected[:, i], err_msg=name)
    np.testing.assert_array_equal(sat, expected[:, -1].astype(bool))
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
    expected = _python(inputs, parameters)
    for i, name in enumerate(codegen.OUTPUTS):
        np.testing.assert_array_equal(out[:, i], expected[:, i], err_msg=name)
    assert 0 < expected[:, -1].sum() < len(expected)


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


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_the_benchmarks_timed_runs_compute_the_law(hosts, native_dir, tmp_path, version):
    """The step cost the bench reports is the cost of steps that give the Python law's outputs."""
    inputs = _random_cases(100, seed=0)
    out, _ = run_tracker_host(
        hosts[version], native_dir / FMU_FILES[version], tmp_path, inputs, {}, repeat=50
    )
    np.testing.assert_array_equal(out, _python(inputs, {}))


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
            assert got == expected
    finally:
        native.close()


@pytest.mark.build
def test_a_native_build_reports_each_binary_and_a_cold_cache(tmp_path, monkeypatch):
    """agvfmu build --native prints these lines: one per binary, and a warning before a target's
    first build (zig then builds that target's C library into its cache: minutes, once)."""
    from agvfmu.fmi import toolchain
    from agvfmu.fmi.native import build as native_build

    lines: list[str] = []
    native_build.build_native_fmu(
        "AGVTrackerNative", "2.0", tmp_path, platforms="host", progress=lines.append
    )
    assert len(lines) == 1 and lines[0].startswith("  AGVTrackerNative (FMI 2.0) linux64: ")
    monkeypatch.setattr(native_build, "is_cold", lambda platform: True)  # as with an empty zig cache
    lines.clear()
    native_build.build_native_fmu(
        "AGVTrackerNative", "3.0", tmp_path, platforms="host", progress=lines.append
    )
    assert (
        "first build for x86_64-linux-gnu.2.17" in lines[0]
        and "zig builds the target's C library" in lines[0]
    )
    assert lines[1].startswith("  AGVTrackerNative (FMI 3.0) x86_64-linux: ")
    # the cache's own state: a fresh zig cache is cold until something was compiled with it
    monkeypatch.setenv("ZIG_GLOBAL_CACHE_DIR", str(tmp_path / "zig-cache"))
    platform = toolchain.PLATFORMS["linux64"]
    assert toolchain.zig_cache_dir() == tmp_path / "zig-cache" and toolchain.is_cold(platform)
    toolchain._mark_warm(platform)
    assert not toolchain.is_cold(platform) and toolchain.is_cold(toolchain.PLATFORMS["win64"])
