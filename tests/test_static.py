"""Static checks: mypy --strict over agvfmu/core, agvfmu/fmi, agvfmu/mavlink and agvfmu/sim (pyproject.toml), ruff."""

import subprocess
import sys
from pathlib import Path


def test_the_package_passes_mypy_strict():
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-m", "mypy"], capture_output=True, text=True, cwd=root, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_code_passes_ruff():
    root = Path(__file__).resolve().parents[1]
    for args in (
        ["check", "agvfmu", "fmu_src", "tests"],
        ["format", "--check", "agvfmu", "fmu_src", "tests"],
    ):
        done = subprocess.run(
            [sys.executable, "-m", "ruff", *args], capture_output=True, text=True, cwd=root, timeout=600
        )
        assert done.returncode == 0, done.stdout + done.stderr


def test_mypy_covers_the_core_the_fmi_layer_the_gateway_and_the_simulators_strictly():
    import tomllib

    config = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["tool"][
        "mypy"
    ]
    assert config["strict"] is True
    assert {"agvfmu/core", "agvfmu/fmi", "agvfmu/mavlink", "agvfmu/sim"} <= set(config["files"])
