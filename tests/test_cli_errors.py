"""A table of bad inputs: every one is status 1 and one line saying why, no traceback, nothing
written outside --out and nothing half-written. Each case runs the real command in a fresh
folder, as a user would."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
AGVFMU = [sys.executable, "-m", "agvfmu"]


def _tree(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


@pytest.fixture
def workdir(tmp_path, fmu_dir):
    """A folder with build/ (the FMUs), broken FMUs, a file where a folder is wanted, bad scenarios."""
    shutil.copytree(fmu_dir, tmp_path / "build")
    (tmp_path / "truncated.fmu").write_bytes((fmu_dir / "AGVTracker.fmu").read_bytes()[:2000])
    (tmp_path / "notazip.fmu").write_text("this is not an FMU\n")
    broken = tmp_path / "broken"
    shutil.copytree(fmu_dir, broken)
    (broken / "AGVPlant.fmu").write_bytes(b"PK\x03\x04 not really")
    (tmp_path / "afile").write_text("a file, not a folder\n")
    (tmp_path / "unknown-key.toml").write_text('name = "x"\n[tracker]\nk5 = 1.0\n')
    (tmp_path / "escape.toml").write_text('name = "../../escape"\n[experiment]\nstop_time = 0.5\n')
    (tmp_path / "absolute.toml").write_text('name = "/tmp/agvfmu-absolute"\n[experiment]\nstop_time = 0.5\n')
    (tmp_path / "bracket[-].toml").write_text('name = "br"\n[tracker]\nk1 = -1.0\n')
    (tmp_path / "foreign.csv").write_text("a,b,c\n1,2,3\n")
    from agvfmu.sim.scenarios import load_scenario
    from agvfmu.sim.simulation import simulate

    simulate(load_scenario("paper-circle"), stop_time=0.5).to_csv(tmp_path / "run.csv")
    return tmp_path


def _run(args, cwd, env=None, timeout=600):
    environment = {**os.environ, "COLUMNS": "200", **(env or {})}
    return subprocess.run(
        [*AGVFMU, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=environment
    )


# (id, arguments, extra environment, what the one line must say)
CASES = [
    ("tracker-truncated", ["simulate", "paper-circle", "--tracker", "truncated.fmu", "--out", "o"], {},
     r"--tracker truncated\.fmu: not an FMU"),
    ("tracker-not-a-zip", ["simulate", "paper-circle", "--tracker", "notazip.fmu", "--out", "o"], {},
     r"--tracker notazip\.fmu: not an FMU"),
    ("tracker-missing", ["simulate", "paper-circle", "--tracker", "nothere.fmu", "--out", "o"], {},
     r"--tracker nothere\.fmu: no such file"),
    ("fmu-dir-broken", ["simulate", "paper-circle", "--fmu-dir", "broken", "--out", "o"], {},
     r"--fmu-dir broken/AGVPlant\.fmu: not an FMU"),
    ("fmu-dir-empty", ["simulate", "paper-circle", "--fmu-dir", "o", "--out", "o"], {},
     r"--fmu-dir o lacks AGVReference\.fmu"),
    ("ssp-not-a-zip", ["simulate", "paper-circle", "--ssp", "notazip.fmu", "--out", "o"], {},
     r"--ssp notazip\.fmu: not an FMU or SSP"),
    ("out-is-a-file", ["simulate", "paper-circle", "--out", "afile"], {}, r"--out afile: exists and is not a folder"),
    ("out-under-a-file", ["simulate", "paper-circle", "--out", "afile/sub"], {}, r"--out afile/sub: cannot write"),
    ("build-out-is-a-file", ["build", "--out", "afile"], {}, r"--out afile: exists and is not a folder"),
    ("paper-out-under-a-file", ["paper", "--out", "afile/x", "--fmu-dir", "build"], {},
     r"--out afile/x: cannot write"),
    ("unknown-scenario", ["simulate", "no[/such]", "--out", "o"], {}, r"no scenario 'no\[/such\]'"),
    ("unknown-key", ["simulate", "unknown-key.toml", "--out", "o"], {}, r"\[tracker\] has no parameter 'k5'"),
    ("bad-gain-in-bracketed-file", ["simulate", "bracket[-].toml", "--out", "o"], {}, r"k1 must be > 0"),
    ("step-zero", ["simulate", "paper-circle", "--step", "0", "--out", "o"], {}, r"--step must be a positive"),
    ("stop-negative", ["simulate", "paper-circle", "--stop", "-1", "--out", "o"], {}, r"--stop must be a positive"),
    ("too-many-steps", ["simulate", "paper-circle", "--step", "1e-6", "--out", "o"], {}, r"pass --force"),
    ("not-whole-steps", ["simulate", "paper-circle", "--stop", "1.005", "--step", "0.01", "--out", "o"], {},
     r"not a whole number"),
    ("tune-out-is-a-file", ["tune", "paper-circle", "--serial", "--out", "afile"], {}, r"--out afile: exists and is not a folder"),
    ("tune-budget-zero", ["tune", "paper-circle", "--serial", "--budget", "0", "--out", "o"], {}, r"--budget must be"),
    ("tune-no-scheduler", ["tune", "paper-circle", "--scheduler", "tcp://127.0.0.1:9", "--out", "o"], {},
     r"--scheduler tcp://127\.0\.0\.1:9: cannot reach the Dask scheduler"),
    ("bench-json-under-a-file", ["bench", "--quick", "--only", "core", "--json", "afile/b.json"], {},
     r"--json afile/b\.json: its folder afile: exists and is not a folder"),
    ("gateway-fmu-not-a-zip", ["gateway", "--connect", "udpin:127.0.0.1:0", "--trajectory", "paper-circle",
      "--fmu", "notazip.fmu"], {}, r"--fmu notazip\.fmu: not an FMU"),
    ("gateway-log-under-a-file", ["gateway", "--connect", "udpin:127.0.0.1:0", "--trajectory", "paper-circle",
      "--log", "afile/run.csv"], {}, r"--log afile/run\.csv: its folder"),
    ("simrover-garbage", ["simrover", "--connect", "garbage"], {}, r"cannot open MAVLink connection 'garbage'"),
    ("simrover-bad-port", ["simrover", "--connect", "tcpin:127.0.0.1:99999"], {},
     r"cannot open MAVLink connection 'tcpin:127\.0\.0\.1:99999'"),
    ("plot-not-a-csv", ["plot", "notazip.fmu"], {}, r"notazip\.fmu"),
    ("plot-missing", ["plot", "nothere.csv"], {}, r"nothere\.csv"),
    ("plot-foreign-csv", ["plot", "foreign.csv"], {}, r"foreign\.csv"),
    ("plot-bad-scenario", ["plot", "run.csv", "--scenario", "nope"], {}, r"--scenario nope"),
    ("unknown-ssp-set", ["simulate", "nope", "--ssp", "build/AGVClosedLoop.ssp", "--out", "o"], {},
     r"has no parameter set 'nope'"),
]  # fmt: skip


@pytest.mark.parametrize("args, env, says", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_bad_input_is_one_line_and_status_1(workdir, args, env, says):
    if "AGVClosedLoop.ssp" in " ".join(args):
        from agvfmu.sim.ssp import pack_ssp

        pack_ssp(workdir / "build", workdir / "build" / "AGVClosedLoop.ssp")
    before = _tree(workdir)
    done = _run(args, workdir, env)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, done.stdout + done.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    assert re.search(says, lines[0]), lines[0]
    after = _tree(workdir)
    assert {p for p in after - before if not p.startswith("o")} == set(), sorted(after - before)
    assert not [p for p in after if p.endswith(".part")]
    assert not [p for p in after - before if p.startswith("o/") and p.endswith((".csv", ".png"))]


def test_a_scenario_name_cannot_write_outside_out(workdir):
    for scenario, stem in (("escape.toml", "escape"), ("absolute.toml", "tmp-agvfmu-absolute")):
        done = _run(["simulate", scenario, "--in-process", "--out", "o"], workdir)
        assert done.returncode == 0, done.stderr
        assert (workdir / "o" / f"{stem}.csv").is_file()
    assert not (workdir.parent.parent / "escape.csv").exists()
    assert not Path("/tmp/agvfmu-absolute.csv").exists()


@pytest.mark.parametrize("in_process", [False, True])
def test_a_diverging_run_writes_what_it_ran_and_exits_1(workdir, in_process):
    from agvfmu.sim.scenarios import load_scenario
    from agvfmu.sim.simulation import simulate

    laggy = ROOT / "models" / "tuning" / "laggy-circle.toml"
    expected = simulate(load_scenario(laggy))  # the paper's gains blow up with this dead time
    assert expected.diverged_at is not None and 1.0 < expected.diverged_at < 10.0
    done = _run(["simulate", str(laggy), "--out", "o"] + (["--in-process"] if in_process else []), workdir)
    assert done.returncode == 1, done.stdout + done.stderr
    (line,) = [x for x in done.stderr.splitlines() if x.strip()]
    assert line.startswith(f"error: laggy-circle diverged at t = {expected.diverged_at:.3f} s")
    rows = (workdir / "o" / "laggy-circle.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == expected.diverged_at and len(rows) == 1 + len(expected.data)
    assert (workdir / "o" / "laggy-circle.png").stat().st_size > 10_000


def test_help_and_messages_keep_their_square_brackets(workdir):
    done = _run(["simulate", "--help"], workdir)
    assert done.returncode == 0
    text = " ".join(done.stdout.split())  # the help wraps lines
    assert "[default: the scenario's]" in text
    assert "[default: build/, built if missing]" in text


def test_version_and_short_help(workdir):
    from agvfmu import __version__

    assert _run(["--version"], workdir).stdout.strip() == f"agvfmu {__version__}"
    assert "Usage" in _run(["-h"], workdir).stdout and "Usage" in _run(["simulate", "-h"], workdir).stdout


def test_an_ssp_run_uses_the_parameter_sets_experiment(workdir):
    from agvfmu.sim.ssp import pack_ssp

    pack_ssp(workdir / "build", workdir / "build" / "AGVClosedLoop.ssp")
    done = _run(
        ["simulate", "warehouse-route", "--ssp", "build/AGVClosedLoop.ssp", "--out", "o", "--no-plot"],
        workdir,
    )
    assert done.returncode == 0, done.stderr
    rows = (workdir / "o" / "warehouse-route.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == pytest.approx(35.0) and len(rows) == 1 + 3501


def test_read_only_output_is_refused_before_any_work(workdir):
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("this machine cannot make a private read-only mount (unshare -m)")
    readonly = workdir / "ro"
    readonly.mkdir()
    command = " ".join(AGVFMU) + f" simulate paper-circle --out {readonly}/out"
    done = subprocess.run(
        ["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o ro tmpfs {readonly} && {command}"],
        cwd=workdir, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1 and len(lines) == 1, done.stderr
    assert "--out" in lines[0] and "Read-only file system" in lines[0]
    assert not (workdir / "build" / "paper-circle.csv").exists()


def test_the_library_refuses_a_broken_fmu_with_its_own_error(workdir):
    from agvfmu.errors import CoSimulationError
    from agvfmu.fmi.instance import FMUInstance

    for name in ("truncated.fmu", "notazip.fmu"):
        with pytest.raises(CoSimulationError, match="not an FMU"):
            FMUInstance(workdir / name)
