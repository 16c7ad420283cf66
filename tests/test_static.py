"""The core's type hints are checked (mypy --strict, configured in pyproject.toml)."""

import subprocess
import sys
from pathlib import Path


def test_core_passes_mypy_strict():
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
