"""A table of bad inputs: every one is status 1 and one line saying why, no traceback, nothing
written outside --out and nothing half-written. Each case runs the real command in a fresh
folder, as a user would."""

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
AGVFMU = [sys.executable, "-m", "agvfmu"]
pytestmark = pytest.mark.build  # the work folder holds the built FMUs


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
    old = tmp_path / "old"  # AGVReference as an agvfmu that numbered from 0 built it
    shutil.copytree(fmu_dir, old)
    _renumber(old / "AGVReference.fmu", -1)
    (tmp_path / "afile").write_text("a file, not a folder\n")
    (tmp_path / "unknown-key.toml").write_text('name = "x"\n[tracker]\nk5 = 1.0\n')
    (tmp_path / "escape.toml").write_text('name = "../../escape"\n[experiment]\nstop_time = 0.5\n')
    (tmp_path / "absolute.toml").write_text('name = "/tmp/agvfmu-absolute"\n[experiment]\nstop_time = 0.5\n')
    (tmp_path / "bracket[-].toml").write_text('name = "br"\n[tracker]\nk1 = -1.0\n')
    (tmp_path / "foreign.csv").write_text("a,b,c\n1,2,3\n")
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "binary.dat").write_bytes(b"\x96\x00\xff" * 100)
    (tmp_path / "no-k1.toml").write_text('name = "no-k1"\n[tracker]\nk2 = 1.4\nk3 = 25.0\nk4 = 5.0\n')
    (tmp_path / "vehicle-twice.toml").write_text(
        'name = "v2"\nvehicle = "rover.toml"\n[vehicle]\nwheel_radius = 0.1\n'
    )
    (tmp_path / "folder").mkdir()
    from agvfmu.sim.scenarios import load_scenario
    from agvfmu.sim.simulation import simulate

    simulate(load_scenario("paper-circle"), stop_time=0.5).to_csv(tmp_path / "run.csv")
    nan = simulate(load_scenario("paper-circle"), stop_time=0.5)
    nan.data[:] = float("nan")
    nan.to_csv(tmp_path / "all-nan.csv")
    return tmp_path


def _renumber(fmu: Path, shift: int) -> None:
    """Shift every value reference in ``fmu``'s modelDescription.xml by ``shift``."""
    import re
    import zipfile

    with zipfile.ZipFile(fmu) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    text = entries["modelDescription.xml"].decode()
    text = re.sub(r'valueReference="(\d+)"', lambda m: f'valueReference="{int(m.group(1)) + shift}"', text)
    entries["modelDescription.xml"] = text.encode()
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in entries.items():
            archive.writestr(name, data)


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
    ("fmu-dir-built-elsewhere", ["simulate", "paper-circle", "--fmu-dir", "old", "--out", "o"], {},
     r"--fmu-dir old: AGVReference\.fmu was built by another agvfmu \(it numbers 'x_ref0' 0, this agvfmu 1\): "
     r"rebuild it with agvfmu build --out old"),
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
    # issue 19's cases: a binary file, an FMU or a folder where a scenario is wanted
    ("binary-scenario", ["simulate", "binary.toml", "--out", "o"], {}, r"binary\.toml: not a scenario file \(TOML text\): it is binary"),
    ("binary-scenario-by-content", ["simulate", "binary.dat", "--out", "o"], {}, r"binary\.dat: not a scenario file"),
    ("fmu-that-is-text", ["simulate", "notazip.fmu", "--out", "o"], {}, r"notazip\.fmu: not an FMU"),
    ("gateway-trajectory-fmu", ["gateway", "--connect", "udpin:127.0.0.1:0", "--trajectory", "build/AGVTracker.fmu"], {},
     r"--trajectory build/AGVTracker\.fmu: not a scenario file \(TOML text\): it is an FMU"),
    ("gateway-trajectory-binary", ["gateway", "--connect", "udpin:127.0.0.1:0", "--trajectory", "binary.toml"], {},
     r"binary\.toml: not a scenario file"),
    ("tune-fmu", ["tune", "build/AGVTracker.fmu", "--serial", "--out", "o"], {}, r"build/AGVTracker\.fmu: not a scenario file .*FMU"),
    ("tune-ssp", ["tune", "build/AGVClosedLoop.ssp", "--serial", "--out", "o"], {}, r"AGVClosedLoop\.ssp: not a scenario file"),
    ("ssp-is-an-fmu", ["simulate", "paper-circle", "--ssp", "build/AGVTracker.fmu", "--out", "o"], {},
     r"--ssp build/AGVTracker\.fmu: an FMU, not an SSP package"),
    ("folder-scenario", ["simulate", "folder", "--out", "o"], {}, r"folder: is a folder, not a scenario file"),
    ("tune-folder-scenario", ["tune", "folder", "--serial", "--out", "o"], {}, r"folder: is a folder"),
    # misleading messages
    ("connect-typo", ["gateway", "--connect", "tpc:127.0.0.1:5760", "--trajectory", "paper-circle"], {},
     r"--connect tpc:127\.0\.0\.1:5760: unknown connection type 'tpc:'"),
    ("identify-connect-typo", ["identify", "--connect", "tpc:127.0.0.1:5760", "--out", "o/v.toml"], {},
     r"unknown connection type 'tpc:'"),
    ("simrover-connect-typo", ["simrover", "--connect", "tcpni:127.0.0.1:5760"], {}, r"unknown connection type 'tcpni:'"),
    ("vehicle-file-and-table", ["simulate", "vehicle-twice.toml", "--in-process", "--out", "o"], {},
     r"vehicle-twice\.toml: gives vehicle twice, as a file .* and as a \[vehicle\] table"),
    ("step-1e-300", ["simulate", "paper-circle", "--step", "1e-300", "--out", "o"], {},
     r"^error: --step 1e-300 s over 20 s is about 2e\+301 steps, more than 1,000,000: pass --force"),
    ("simrover-max-rate-named-as-the-flag", ["simrover", "--max-rate", "-1"], {}, r"^error: --max-rate must be > 0"),
    ("simrover-dead-time-named-as-the-flag", ["simrover", "--speed-dead-time", "-1"], {}, r"^error: --speed-dead-time must be >= 0"),
    ("gateway-rate-named-as-the-flag", ["gateway", "--connect", "udpin:127.0.0.1:0", "--trajectory", "line", "--rate", "-1"],
     {}, r"^error: --rate must be > 0"),
    # accepted silently before
    ("baud-on-tcp", ["gateway", "--connect", "tcp:127.0.0.1:9", "--baud", "57600", "--trajectory", "paper-circle"], {},
     r"--baud 57600: applies to a serial link, not to --connect tcp:127\.0\.0\.1:9"),
    ("identify-baud-on-udp", ["identify", "--connect", "udpin:127.0.0.1:0", "--baud", "9600", "--out", "o/v.toml"], {},
     r"--baud 9600: applies to a serial link"),
    ("simrover-negative-duration", ["simrover", "--duration", "-1"], {}, r"--duration must be >= 0 s"),
    ("scenario-without-k1", ["simulate", "no-k1.toml", "--in-process", "--out", "o"], {},
     r"no-k1\.toml: \[tracker\] gives k2, k3, k4 but not k1: give all four gains"),
    ("plot-all-nan", ["plot", "all-nan.csv"], {}, r"all-nan\.csv: no row has a finite time and position"),
    ("tune-huge-family", ["tune", "paper-circle", "--serial", "--family-size", "100000", "--out", "o"], {},
     r"--budget 640 x --family-size 100000 is 64,000,000 runs .* pass --force"),
    # the vehicle the FMU loop cannot run, names that do not exist, fmpy's flags
    ("vehicle-the-fmus-cannot-run", ["simulate", "paper-circle", "--vehicle", "skid-steer-s8", "--out", "o"], {},
     r"the FMU loop cannot run paper-circle's vehicle response \(skid-steer-s8\): it has two dead times .* --in-process"),
    ("unknown-vehicle", ["simulate", "paper-circle", "--vehicle", "nope", "--in-process", "--out", "o"], {},
     r"no vehicle file 'nope'.*skid-steer-s8"),
    ("start-value-unknown", ["simulate", "paper-circle", "--in-process", "--start-values", "k9", "1", "--out", "o"], {},
     r"--start-values k9: no such parameter"),
    ("start-value-not-a-number", ["simulate", "paper-circle", "--in-process", "--start-values", "k1", "abc", "--out", "o"], {},
     r"--start-values k1 abc: not a number"),
    ("start-value-bad-gain", ["simulate", "paper-circle", "--in-process", "--start-values", "k1", "-1", "--out", "o"], {},
     r"--start-values: .*k1 must be > 0"),
    ("fmu-start-value-unknown", ["simulate", "build/AGVReference.fmu", "--start-values", "v_ref9", "1", "--out", "o"], {},
     r"--start-values v_ref9: no such variable in build/AGVReference\.fmu \(settable: .*v_ref0"),
    ("fmu-start-value-output", ["simulate", "build/AGVReference.fmu", "--start-values", "x_ref", "1", "--out", "o"], {},
     r"--start-values x_ref: a output, not settable"),
    ("output-file-not-csv", ["simulate", "paper-circle", "--in-process", "--output-file", "o/run.txt"], {},
     r"--output-file o/run\.txt: must be a \.csv file"),
    ("output-file-under-a-file", ["simulate", "paper-circle", "--in-process", "--output-file", "afile/run.csv"], {},
     r"--output-file afile/run\.csv: its folder"),
    ("info-missing", ["info", "nothere.fmu"], {}, r"FMU\|SSP nothere\.fmu: no such file"),
    ("info-not-a-zip", ["info", "notazip.fmu"], {}, r"notazip\.fmu: not an FMU or SSP package"),
    ("validate-an-ssp", ["validate", "build/AGVClosedLoop.ssp"], {}, r"AGVClosedLoop\.ssp: not an FMU"),
    ("validate-truncated", ["validate", "truncated.fmu"], {}, r"truncated\.fmu: not an FMU"),
]  # fmt: skip

# (id, arguments, what the one line must say): usage errors, status 2, before any work
USAGE = [
    ("in-process-and-native", ["simulate", "paper-circle", "--in-process", "--native", "--out", "o"],
     r"--in-process and --native: choose one"),
    ("ssp-and-native", ["simulate", "paper-circle", "--ssp", "build/AGVClosedLoop.ssp", "--native", "--out", "o"],
     r"--native and --ssp: choose one"),
    ("in-process-and-tracker", ["simulate", "paper-circle", "--in-process", "--tracker", "build/AGVTracker.fmu"],
     r"--in-process and --tracker: the in-process loop runs no FMUs"),
    ("ssp-scenario-and-ssp", ["simulate", "build/AGVClosedLoop.ssp", "--ssp", "build/AGVClosedLoop.ssp"],
     r"is an SSP package, which carries its own FMUs: drop --ssp"),
    ("fmu-alone-and-vehicle", ["simulate", "build/AGVTracker.fmu", "--vehicle", "skid-steer-s8"],
     r"is an FMU, run alone \(as fmpy runs it\): --vehicle is an option of the closed loop"),
    ("unknown-option", ["simulate", "paper-circle", "--stpo", "1"], r"No such option: --stpo .*see 'agvfmu simulate -h'"),
    ("missing-argument", ["tune"], r"Missing argument 'SCENARIO'"),
    ("start-values-without-a-value", ["simulate", "paper-circle", "--start-values"], r"--start-values"),
    ("bad-on-exit", ["gateway", "--connect", "udpin:127.0.0.1:0", "--trajectory", "line", "--on-exit", "park"],
     r"--on-exit"),
]  # fmt: skip


def _one_line_and_nothing_written(workdir, args, env, says, status):
    if "AGVClosedLoop.ssp" in " ".join(args):
        from agvfmu.sim.ssp import pack_ssp

        pack_ssp(workdir / "build", workdir / "build" / "AGVClosedLoop.ssp")
    before = _tree(workdir)
    done = _run(args, workdir, env)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == status, done.stdout + done.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    assert re.search(says, lines[0]), lines[0]
    after = _tree(workdir)
    assert {p for p in after - before if not p.startswith("o")} == set(), sorted(after - before)
    assert not [p for p in after if p.endswith(".part")]
    assert not [p for p in after - before if p.startswith("o/") and p.endswith((".csv", ".png"))]
    return lines[0]


@pytest.mark.parametrize("args, env, says", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_bad_input_is_one_line_and_status_1(workdir, args, env, says):
    _one_line_and_nothing_written(workdir, args, env, says, 1)


@pytest.mark.parametrize("args, says", [c[1:] for c in USAGE], ids=[c[0] for c in USAGE])
def test_a_usage_error_is_one_line_and_status_2(workdir, args, says):
    _one_line_and_nothing_written(workdir, args, {}, says, 2)


def _interrupted(args, cwd, ready, signum, whole_group=True, timeout=240):
    """Run a command, signal it once ``ready(stdout so far, cwd)`` holds; (status, stdout, stderr).

    ``whole_group``: the signal goes to the command's process group, as a terminal's Ctrl-C
    does (so every process the command started gets it too).
    """
    process = subprocess.Popen(
        [*AGVFMU, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, env={**os.environ, "COLUMNS": "200"},
    )  # fmt: skip
    seen = []
    reader = threading.Thread(target=lambda: seen.extend(process.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout
    while not ready("".join(seen), cwd):
        assert process.poll() is None, f"ended before it was ready: {process.stderr.read()}"
        assert time.monotonic() < deadline, "never ready: " + "".join(seen)
        time.sleep(0.05)
    (os.killpg if whole_group else os.kill)(process.pid, signum)
    err = process.stderr.read()
    process.wait(timeout=120)
    reader.join(timeout=10)
    return process.returncode, "".join(seen), err


def _part_exists(_out, cwd):
    return any(cwd.rglob("*.part"))


@pytest.mark.realtime
@pytest.mark.parametrize(
    "engine, signum",
    [("fmus", signal.SIGINT), ("fmus", signal.SIGTERM), ("in-process", signal.SIGINT),
     ("in-process", signal.SIGTERM), ("native", signal.SIGINT)],
    ids=["fmus-sigint", "fmus-sigterm", "in-process-sigint", "in-process-sigterm", "native-sigint"],
)  # fmt: skip
def test_an_interrupted_simulation_exits_128_plus_the_signal_in_one_line_and_leaves_nothing(
    workdir, native_dir, engine, signum
):
    flags = {"fmus": ["--fmu-dir", "build"], "in-process": ["--in-process"],
             "native": ["--native", "--fmu-dir", str(native_dir)]}[engine]  # fmt: skip
    args = ["simulate", "paper-circle", "--step", "0.001", "--stop", "900", "--force", "--out", "o", *flags]
    status, out, err = _interrupted(args, workdir, _part_exists, signum)
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 128 + signum, out + err
    assert lines == [f"error: interrupted by {signal.Signals(signum).name}"], err
    assert not list(workdir.rglob("*.part")) and not (workdir / "o" / "paper-circle.csv").exists()
    assert "Traceback" not in out + err and "fatal" not in out + err


@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.parametrize("signum, whole_group", [(signal.SIGINT, True), (signal.SIGTERM, False)],
                         ids=["ctrl-c-to-the-group", "sigterm-to-the-command"])  # fmt: skip
def test_an_interrupted_tuning_on_dask_says_one_line_and_no_worker_speaks(tmp_path, signum, whole_group):
    def evaluating(out, _cwd):
        return "of 640" in out  # a tenth of the evaluations done: the workers are busy

    args = ["tune", "paper-circle", "--budget", "640", "--workers", "2", "--out", "o"]
    status, out, err = _interrupted(args, tmp_path, evaluating, signum, whole_group)
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 128 + signum, out + err
    assert lines == [f"error: interrupted by {signal.Signals(signum).name}"], err
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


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
