"""Shared fixtures: the FMUs, built once per test session from fmu_src/."""

from pathlib import Path

import pytest

from agvfmu.fmi.build import build_fmus


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fmus")
    build_fmus(folder)
    return folder


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory) -> Path:
    from agvfmu.fmi.native.build import build_native

    folder = tmp_path_factory.mktemp("native")
    build_native(folder, platforms="host")  # this machine's binaries only: every platform is slow
    return folder


@pytest.fixture(scope="session")
def native_all_dir(tmp_path_factory) -> Path:
    """The six native FMUs as ``agvfmu build --native`` writes them: binaries for every platform."""
    from agvfmu.fmi.native.build import build_native

    folder = tmp_path_factory.mktemp("native_all")
    build_native(folder)
    return folder


@pytest.fixture(params=["pythonfmu", "native-fmi2", "native-fmi3"])
def tracker_path(request, fmu_dir, native_dir) -> Path:
    """Each tracker FMU: the pythonfmu one and the native C ones (FMI 2.0 and 3.0)."""
    from agvfmu.fmi.native.build import FMU_FILES

    return {
        "pythonfmu": fmu_dir / "AGVTracker.fmu",
        "native-fmi2": native_dir / FMU_FILES["2.0"],
        "native-fmi3": native_dir / FMU_FILES["3.0"],
    }[request.param]


_BUILT = {"fmu_dir", "native_dir", "native_all_dir", "tracker_path"}
"""The session fixtures that build FMUs: a test that uses one is marked ``build``."""


def pytest_collection_modifyitems(config, items):
    """Tests that need built FMUs are marked ``build``; tests marked ``sitl`` are skipped, saying why,
    when no ArduPilot SITL is given (tests/helpers/sitl.py)."""
    from tests.helpers.sitl import SKIP_REASON, sitl_folder

    for item in items:
        if _BUILT & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.build)
    if sitl_folder() is not None:
        return
    skip = pytest.mark.skip(reason=SKIP_REASON)
    for item in items:
        if "sitl" in item.keywords:
            item.add_marker(skip)
