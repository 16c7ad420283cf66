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
    assert data.shape == (n + 1, len(COLUMNS) + 1)
    np.testing.assert_allclose(data[:, :-1], expected.data, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(data[:, -1].astype(bool), expected.saturated)
    assert expected.saturated.any()


def test_c_host_without_python_home_fails_cleanly(host, fmu_dir, tmp_path):
    """Without the environment the documentation asks for, instantiation fails, no crash."""
    config = _config(load_scenario("paper-circle"), fmu_dir, tmp_path, 0.01, 10)
    env = _clean_environment(AGVFMU_LIBPYTHON="/nonexistent/libpython.so")
    env = {k: v for k, v in env.items() if k != "PYTHONHOME"}
    done = subprocess.run(
        [str(host), str(config), str(tmp_path / "x.csv")],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert done.returncode == 2 and "fmi2Instantiate failed" in done.stderr
    assert "libpython" in done.stderr
