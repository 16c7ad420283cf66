"""The FMUs in a C host, loaded by dlopen as a Modelica or Simulink-style tool loads them."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description

from agvfmu.fmi.build import libpython_path
from agvfmu.fmi.interface import POSE_SIGNALS, REFERENCE_SIGNALS, TRACKER
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import COLUMNS, simulate

HOST_SOURCE = Path(__file__).parent / "c_host" / "closed_loop_host.c"
KINDS = {"reference": "AGVReference", "tracker": "AGVTracker", "plant": "AGVPlant"}


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.fail("the C host test needs gcc (apt-get install gcc)")
    binary = tmp_path_factory.mktemp("host") / "closed_loop_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    done = subprocess.run(
        [
            compiler,
            "-O2",
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            f"-I{headers}",
            "-o",
            str(binary),
            str(HOST_SOURCE),
            "-ldl",
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    return binary


def _config(scenario, fmu_dir, folder, h, n):
    lines = []
    parameters = scenario.fmu_parameters()
    refs = {}
    for kind, name in KINDS.items():
        path = fmu_dir / f"{name}.fmu"
        md = read_model_description(str(path))
        unzipped = extract(str(path), unzipdir=str(folder / name))
        lines.append(f"fmu {kind} {unzipped} {md.coSimulation.modelIdentifier} {md.guid}")
        variables = {v.name: v for v in md.modelVariables}
        for parameter, value in parameters[name].items():
            v = variables[parameter]
            if v.type == "Real":
                lines.append(f"real {kind} {v.valueReference} {float(value)!r}")
            elif v.type == "Integer":
                lines.append(f"integer {kind} {v.valueReference} {int(value)}")
            else:
                lines.append(f"string {kind} {v.valueReference} {value}")
        refs[kind] = {n: v.valueReference for n, v in variables.items()}
    lines.append(f"grid 0.0 {h!r} {n}")
    groups = {
        "ref_out": ("reference", REFERENCE_SIGNALS),
        "pose_out": ("plant", POSE_SIGNALS),
        "tracker_in": ("tracker", TRACKER.inputs),
        "tracker_out": (
            "tracker",
            ("x_e", "y_e", "theta_e", "v_cmd", "omega_cmd", "omega_left", "omega_right"),
        ),
        "saturated": ("tracker", ("saturated",)),
        "wheels_in": ("plant", ("omega_left", "omega_right")),
    }
    for group, (kind, names) in groups.items():
        lines.append(f"refs {group} " + " ".join(str(refs[kind][n]) for n in names))
    config = folder / "loop.cfg"
    config.write_text("\n".join(lines) + "\n")
    return config


def _clean_environment(**extra):
    """What a C tool's process has: no virtual environment, no Python variables."""
    keep = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("PYTHON", "VIRTUAL_ENV", "LD_PRELOAD", "CONDA"))
    }
    keep["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    keep.update(extra)
    return keep


@pytest.mark.parametrize("preload", [True, False], ids=["LD_PRELOAD+PYTHONHOME", "PYTHONHOME only"])
def test_paper_circle_in_a_c_host_matches_python(host, fmu_dir, tmp_path, preload):
    scenario = load_scenario("paper-circle").replace(tracker={"wheel_speed_max": 30.0})
    h, n = 0.01, 2000
    config = _config(scenario, fmu_dir, tmp_path, h, n)
    env = _clean_environment(PYTHONHOME=sys.base_prefix)
    if preload:
        env["LD_PRELOAD"] = libpython_path()
    out = tmp_path / "loop.csv"
    done = subprocess.run(
        [str(host), str(config), str(out)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    data = np.loadtxt(out, delimiter=",", ndmin=2)
    expected = simulate(scenario, step=h, stop_time=n * h)
    written = COLUMNS.index("saturated")  # the host writes the columns before it, then saturated
    assert data.shape == (n + 1, written + 1)
    np.testing.assert_allclose(data[:, :-1], expected.data[:, :written], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(data[:, -1].astype(bool), expected.saturated)
    assert expected.saturated.any()


_STDLIB = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/os.py"
_WRONG_ENVIRONMENTS = {
    # name: (variables set, variables removed, what the guard's log line must say)
    "missing libpython": (
        {"PYTHONHOME": sys.base_prefix, "AGVFMU_LIBPYTHON": "/nonexistent/libpython.so"},
        (),
        ["cannot load libpython /nonexistent/libpython.so (AGVFMU_LIBPYTHON)", "set AGVFMU_LIBPYTHON="],
    ),
    "wrong PYTHONHOME": (
        {"PYTHONHOME": "/nonexistent"},
        (),
        [f"PYTHONHOME=/nonexistent holds no /nonexistent/{_STDLIB}", "set PYTHONHOME to"],
    ),
    "PYTHONHOME unset": ({}, ("PYTHONHOME",), ["PYTHONHOME is not set", "set PYTHONHOME to"]),
}


@pytest.mark.parametrize("case", _WRONG_ENVIRONMENTS)
def test_c_host_in_a_wrong_environment_fails_cleanly_saying_what_to_set(host, fmu_dir, tmp_path, case):
    """Instantiation returns NULL with the guard's reason; Python never aborts the host."""
    extra, removed, said = _WRONG_ENVIRONMENTS[case]
    config = _config(load_scenario("paper-circle"), fmu_dir, tmp_path, 0.01, 10)
    env = {k: v for k, v in _clean_environment(**extra).items() if k not in removed}
    done = subprocess.run(
        [str(host), str(config), str(tmp_path / "x.csv")],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    # the host's own exit for a NULL from fmi2Instantiate (a crash or abort is negative or 1)
    assert done.returncode == 2, done.stderr[-3000:]
    lines = done.stderr.splitlines()
    assert lines[-1] == "host: fmi2Instantiate failed" and "Fatal Python error" not in done.stderr
    reason = lines[-2]  # the first FMU's instantiation, logged through the host's logger
    assert reason.startswith("[reference] status 4 logStatusFatal: agvfmu guard: "), reason
    for text in said:
        assert text in reason
    if "PYTHONHOME" in case:  # says what PYTHONHOME must hold, and names no path of the build machine
        assert reason.endswith(f"the folder holding {_STDLIB}") and sys.base_prefix not in reason
