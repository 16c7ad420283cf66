"""Shared fixtures: the FMUs, built once per test session from fmu_src/."""

from pathlib import Path

import pytest

from agvfmu.fmu_build import build_fmus


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fmus")
    build_fmus(folder)
    return folder
