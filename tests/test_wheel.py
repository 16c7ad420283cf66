"""The wheel is the product: built from the checkout, installed into a fresh virtual
environment, and used from a folder outside the checkout, the commands work: with every extra
(``agvfmu[all]``), and in the base install, which runs simulate, the FMUs, the gateway, identify
and the simulated rover, and says which extra a command it cannot run needs."""

import csv
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.build]


def _run(command, cwd, timeout=900, env=None):
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert done.returncode == 0, f"{command}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(ROOT)], ROOT)
    (path,) = out.glob("agvfmu-*.whl")
    return path


def _venv(wheel, tmp_path_factory, extras=""):
    venv = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", str(venv)], venv)
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", f"{wheel}{extras}"], venv)
    return venv / "bin"


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """A fresh venv with the wheel and all its extras installed (from the package index)."""
    return _venv(wheel, tmp_path_factory, "[all]")


@pytest.fixture(scope="module")
def installed_base(wheel, tmp_path_factory):
    """A fresh venv with the wheel alone: its base dependencies, no extra."""
    return _venv(wheel, tmp_path_factory)


def _outside_env():
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AGVFMU_MODELS", "VIRTUAL_ENV")}


def test_the_wheel_carries_everything_the_commands_need(wheel):
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    in_tree = {p.relative_to(ROOT).as_posix() for p in (ROOT / "agvfmu").rglob("*.py")}
    assert in_tree <= names, sorted(in_tree - names)
    for source, inside in (("fmu_src", "agvfmu/fmu_src"), ("models", "agvfmu/models")):
        for path in (ROOT / source).rglob("*"):
            if path.is_file():
                assert f"{inside}/{path.relative_to(ROOT / source).as_posix()}" in names, path
    for path in (ROOT / "agvfmu").rglob("*"):
        if path.suffix in (".c", ".h"):
            assert path.relative_to(ROOT).as_posix() in names, path
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert not any(n.startswith(("tests/", "build/")) for n in names)


def test_building_the_wheel_leaves_nothing_in_build(wheel):
    assert (
        sorted(p.name for p in (ROOT / "build").iterdir() if p.name not in (".gitkeep",) and p.is_dir()) == []
    )


def test_the_installed_commands_work_outside_the_checkout(installed, tmp_path):
    env = _outside_env()
    agvfmu = str(installed / "agvfmu")
    listed = _run([agvfmu, "scenarios"], tmp_path, env=env).stdout
    for name in ("paper-linear", "paper-circle", "straight-line", "warehouse-route", "laggy-circle",
                 "field-family", "skid-steer-s8"):  # fmt: skip
        assert name in listed
    _run([agvfmu, "build", "--out", "fmus"], tmp_path, env=env)
    built = sorted(p.name for p in (tmp_path / "fmus").iterdir())
    assert built == ["AGVClosedLoop.ssp", "AGVPlant.fmu", "AGVReference.fmu", "AGVTracker.fmu"]
    _run([agvfmu, "simulate", "paper-circle", "--out", "runs"], tmp_path, env=env)  # builds ./build
    assert (tmp_path / "build" / "AGVTracker.fmu").is_file()
    with open(tmp_path / "runs" / "paper-circle.csv", newline="") as table:
        rows = list(csv.DictReader(table))
    assert len(rows) == 2001 and abs(float(rows[-1]["x_e"])) < 1e-6
    assert (tmp_path / "runs" / "paper-circle.png").stat().st_size > 10_000
    _run([agvfmu, "paper", "--no-extras", "--fmu-dir", "fmus", "--out", "paper"], tmp_path, env=env)
    summary = (tmp_path / "paper" / "summary.md").read_text()
    assert "paper-linear" in summary and "paper-circle" in summary
    # the installed package is the one that ran, not the checkout
    where = _run(
        [str(installed / "python"), "-c", "import agvfmu; print(agvfmu.__file__)"], tmp_path, env=env
    )
    assert str(ROOT) not in where.stdout


def test_the_shipped_names_work_from_the_wheel_outside_the_checkout(installed, tmp_path):
    env = _outside_env()
    agvfmu = str(installed / "agvfmu")
    _run([agvfmu, "tune", "laggy-circle", "--serial", "--budget", "32", "--family-size", "2", "--out", "t"],
         tmp_path, env=env)  # fmt: skip
    assert (tmp_path / "t" / "laggy-circle-tuned.toml").is_file() and (
        tmp_path / "t" / "laggy-circle-tuning.png"
    ).is_file()
    _run([agvfmu, "simulate", "paper-circle", "--vehicle", "skid-steer-s8", "--in-process", "--stop", "2",
          "--no-plot", "--out", "v"], tmp_path, env=env)  # fmt: skip
    assert (tmp_path / "v" / "paper-circle.csv").is_file()


def test_the_base_install_runs_the_core_commands_and_names_the_extra_the_others_need(
    installed_base, installed, tmp_path
):
    env = _outside_env()
    python, agvfmu = str(installed_base / "python"), str(installed_base / "agvfmu")
    present = _run([python, "-c", "import importlib.util as u; print([m for m in ('matplotlib', 'dask', "
                    "'distributed', 'ziglang', 'scipy', 'fmpy', 'pymavlink') if u.find_spec(m)])"], tmp_path, env=env)  # fmt: skip
    assert present.stdout.strip() == "['scipy', 'fmpy', 'pymavlink']"  # scipy: identify's fit
    done = _run([agvfmu, "simulate", "paper-circle", "--in-process", "--out", "runs"], tmp_path, env=env)
    assert (tmp_path / "runs" / "paper-circle.csv").is_file() and not (
        tmp_path / "runs" / "paper-circle.png"
    ).exists()
    assert "pip install 'agvfmu[plot]'" in done.stdout
    # the FMUs, built elsewhere (here: by the full install), run in the base install
    _run([str(installed / "agvfmu"), "build", "--out", "fmus"], tmp_path, env=env)
    _run(
        [agvfmu, "simulate", "warehouse-route", "--fmu-dir", "fmus", "--no-plot", "--out", "runs"],
        tmp_path,
        env=env,
    )
    _run([agvfmu, "validate", "fmus/AGVTracker.fmu"], tmp_path, env=env)
    for command in ("gateway", "identify", "simrover"):
        assert "Usage" in _run([agvfmu, command, "-h"], tmp_path, env=env).stdout
    for args, extra in ((["build", "--out", "b"], "native"), (["tune", "paper-circle", "--out", "t"], "tune"),
                        (["plot", "runs/paper-circle.csv"], "plot"),
                        (["simulate", "paper-circle", "--out", "s"], "native")):  # fmt: skip
        done = subprocess.run(
            [agvfmu, *args], cwd=tmp_path, capture_output=True, text=True, env=env, timeout=600
        )
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        assert done.returncode == 1 and len(lines) == 1, done.stdout + done.stderr
        assert f"pip install 'agvfmu[{extra}]'" in lines[0], lines[0]
