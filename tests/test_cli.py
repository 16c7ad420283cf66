"""The command line, run as a user runs it: real processes, real files, real exit codes."""

import csv
import subprocess
import sys
from pathlib import Path

from agvfmu.sim.simulation import COLUMNS

AGVFMU = [sys.executable, "-m", "agvfmu"]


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


def test_build_writes_three_fmus_and_the_ssp_package(tmp_path):
    done = _run("build", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "AGVClosedLoop.ssp",
        "AGVPlant.fmu",
        "AGVReference.fmu",
        "AGVTracker.fmu",
    ]


def test_paper_job_prints_the_table_and_writes_the_summary(tmp_path):
    done = _run(
        "paper",
        "--no-extras",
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
    for name in ("paper-linear", "paper-circle"):
        assert (tmp_path / "res" / f"{name}.csv").is_file()
        assert (tmp_path / "res" / f"{name}.png").is_file()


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
