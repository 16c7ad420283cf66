"""The command line, run as a user runs it: real processes, real files, real exit codes."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agvfmu.sim.simulation import COLUMNS

AGVFMU = [sys.executable, "-m", "agvfmu"]
pytestmark = pytest.mark.build  # the commands build or run the FMUs


def _run(*args, cwd):
    return subprocess.run([*AGVFMU, *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def test_simulate_writes_the_csv_and_the_figure(fmu_dir, tmp_path):
    done = _run(
        "simulate",
        "paper-circle",
        "--step",
        "0.01",
        "--stop",
        "5",
        "--out",
        str(tmp_path),
        "--fmu-dir",
        str(fmu_dir),
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    with (tmp_path / "paper-circle.csv").open() as stream:
        rows = list(csv.reader(stream))
    assert tuple(rows[0]) == COLUMNS
    assert len(rows) == 1 + 501
    assert float(rows[-1][0]) == 5.0
    assert (tmp_path / "paper-circle.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "paper-circle" in done.stdout


@pytest.mark.slow
def test_build_writes_three_fmus_and_the_ssp_package(tmp_path):
    done = _run("build", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "AGVClosedLoop.ssp",
        "AGVPlant.fmu",
        "AGVReference.fmu",
        "AGVTracker.fmu",
    ]


@pytest.mark.slow
def test_paper_job_prints_the_table_and_writes_the_summary(tmp_path):
    done = _run(
        "paper",
        "--out",
        str(tmp_path / "res"),
        "--fmu-dir",
        str(tmp_path / "fmus"),
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    summary = (tmp_path / "res" / "summary.md").read_text()
    assert "paper-linear" in summary and "paper-circle" in summary
    assert "under 4 s" in summary  # the paper's claim, beside what was measured
    names = ("paper-linear", "paper-circle", "straight-line", "warehouse-route", "paper-circle-limit-20")
    for name in names:
        assert (tmp_path / "res" / f"{name}.csv").is_file()
        assert (tmp_path / "res" / f"{name}.png").is_file()
    rows = {line.split(" | ")[0].strip("| "): line.split(" | ") for line in summary.splitlines()[2:]}
    header = [cell.strip("| ") for cell in summary.splitlines()[0].split(" | ")]
    limited, free = rows["paper-circle-limit-20"], rows["paper-circle"]
    column = {name: header.index(name) for name in header}
    assert (
        limited[column["wheel limit (rad/s)"]] == "20 rad/s" and free[column["wheel limit (rad/s)"]] == "none"
    )
    driven, asked = (
        float(limited[column["peak v driven (m/s)"]]),
        float(limited[column["law's peak v (m/s)"]]),
    )
    assert driven <= 2.0 < asked  # what the plant got under 20 rad/s on 0.1 m wheels, not the request
    assert float(free[column["peak v driven (m/s)"]]) > 3.5
    # a line per stage, off a terminal too: every FMU built and every run said before it starts
    for line in ("building AGVTracker", "building AGVPlant", "building AGVReference",
                 *(f"simulating {name} (through the FMUs" for name in names)):  # fmt: skip
        assert line in done.stdout, line


def test_bad_input_exits_non_zero_with_a_readable_message(tmp_path, fmu_dir):
    done = _run("simulate", "no-such-scenario", "--out", str(tmp_path), cwd=tmp_path)
    assert done.returncode == 1
    assert "no scenario 'no-such-scenario'" in done.stderr and "paper-circle" in done.stderr
    assert "Traceback" not in done.stderr
    done = _run(
        "simulate",
        "paper-circle",
        "--step",
        "0.03",
        "--fmu-dir",
        str(fmu_dir),
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    assert done.returncode == 1 and "whole number" in done.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[tracker]\nk3 = -2.0\n')
    done = _run("simulate", str(bad), "--in-process", "--out", str(tmp_path), cwd=tmp_path)
    assert done.returncode == 1 and "Gains.k3 must be > 0" in done.stderr
    assert not list(Path(tmp_path).glob("bad.csv"))


@pytest.mark.slow
def test_build_native_adds_the_c_tracker_and_its_ssp_package(tmp_path):
    done = _run("build", "--native", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"AGVTrackerNative.fmu", "AGVTrackerNative-fmi3.fmu", "AGVClosedLoopNative.ssp"} <= names
    done = _run(
        "simulate",
        "paper-linear",
        "--stop",
        "2",
        "--no-plot",
        "--fmu-dir",
        str(tmp_path / "out"),
        "--tracker",
        str(tmp_path / "out" / "AGVTrackerNative-fmi3.fmu"),
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "paper-linear.csv").is_file()


def test_scenarios_lists_every_shipped_scenario_and_vehicle_by_the_name_commands_take(tmp_path):
    from agvfmu.sim.scenarios import shipped_scenarios, shipped_vehicles

    done = _run("scenarios", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    listed = [line.split()[0] for line in done.stdout.splitlines() if line.startswith("  ")]
    assert sorted(listed) == sorted([*shipped_scenarios(), *shipped_vehicles()])
    assert "laggy-circle" in listed and "skid-steer-s8" in listed


def test_an_fmu_runs_alone_as_fmpy_runs_it_with_start_values_and_an_output_file(fmu_dir, tmp_path):
    from fmpy import simulate_fmu

    fmu = fmu_dir / "AGVReference.fmu"
    done = _run("simulate", str(fmu), "--start-values", "v_ref0", "0.4", "omega_ref0", "-0.2",
                "--stop", "3", "--output-file", str(tmp_path / "alone" / "ref.csv"), cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = np.genfromtxt(tmp_path / "alone" / "ref.csv", delimiter=",", names=True)
    expected = simulate_fmu(str(fmu), stop_time=3.0, output_interval=0.01,
                            start_values={"v_ref0": 0.4, "omega_ref0": -0.2})  # fmt: skip
    assert len(rows) == len(expected) == 301
    for name in ("x_ref", "y_ref", "theta_ref", "v_ref"):
        np.testing.assert_allclose(rows[name], expected[name], rtol=0, atol=1e-12)
    assert rows["v_ref"][-1] == 0.4 and rows["omega_ref"][-1] == -0.2


def test_start_values_set_the_scenarios_parameters_by_fmu_variable_name(tmp_path):
    from agvfmu.sim.scenarios import load_scenario
    from agvfmu.sim.simulation import simulate

    done = _run("simulate", "paper-circle", "--in-process", "--stop", "2", "--no-plot",
                "--start-values", "k3", "10", "plant.x0", "0.6", "wheel_speed_max", "30",
                "--output-file", str(tmp_path / "run.csv"), cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    scenario = load_scenario("paper-circle").replace(
        tracker={"k3": 10.0, "wheel_speed_max": 30.0}, plant={"x0": 0.6, "wheel_speed_max": 30.0}
    )
    expected = simulate(scenario, stop_time=2.0)
    rows = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(rows, expected.data)


def test_an_ssp_package_is_a_scenario_with_its_bound_parameter_set(fmu_dir, tmp_path):
    from agvfmu.sim.ssp import pack_ssp

    ssp = pack_ssp(fmu_dir, tmp_path / "loop.ssp")
    done = _run("simulate", str(ssp), "--stop", "2", "--no-plot", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    through = np.loadtxt(tmp_path / "o" / "paper-circle.csv", delimiter=",", skiprows=1)
    done = _run("simulate", "paper-circle", "--in-process", "--stop", "2", "--no-plot",
                "--out", str(tmp_path / "p"), cwd=tmp_path)  # fmt: skip
    alone = np.loadtxt(tmp_path / "p" / "paper-circle.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(through - alone)) < 1e-12


def test_info_and_validate_an_fmu_and_an_ssp(fmu_dir, tmp_path):
    from agvfmu.sim.ssp import pack_ssp

    done = _run("info", str(fmu_dir / "AGVPlant.fmu"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    for said in ("FMI version       2.0", "linux64, win64", "Default experiment", "Stop time   20.0",
                 "Documentation (documentation/index.html)"):  # fmt: skip
        assert said in text, said
    (row,) = [line.split() for line in text.splitlines() if line.split()[:1] == ["wheel_accel_max"]]
    assert row[1:6] == ["parameter", "fixed", "Real", "0.0", "rad/s2"]
    done = _run("info", str(pack_ssp(fmu_dir, tmp_path / "loop.ssp")), cwd=tmp_path)
    assert done.returncode == 0 and "reference.x_ref       tracker.x_ref" in done.stdout
    assert "resources/paper-circle.ssv" in done.stdout
    done = _run("validate", str(fmu_dir / "AGVTracker.fmu"), cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "no problems found" in done.stdout and "instantiates with its GUID" in done.stdout
