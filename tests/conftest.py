"""Shared fixtures: the FMUs, built once per test run from fmu_src/ (once for all of pytest-xdist's
workers: the first that needs a set builds it, the others wait on its lock file)."""

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest


def _built_once(tmp_path_factory, name: str, build: Callable[[Path], object]) -> Path:
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the run's folder, shared by its workers
    folder, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.exists():
                shutil.rmtree(folder, ignore_errors=True)
                folder.mkdir(parents=True)
                build(folder)
                done.touch()
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return folder


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    from agvfmu.fmi.build import build_fmus

    return _built_once(tmp_path_factory, "fmus", build_fmus)


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory) -> Path:
    from agvfmu.fmi.native.build import build_native

    # this machine's binaries only: every platform is slow
    return _built_once(tmp_path_factory, "native", lambda folder: build_native(folder, platforms="host"))


@pytest.fixture(scope="session")
def native_all_dir(tmp_path_factory) -> Path:
    """The six native FMUs as ``agvfmu build --native`` writes them: binaries for every platform."""
    from agvfmu.fmi.native.build import build_native

    return _built_once(tmp_path_factory, "native_all", build_native)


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
_SLOW = {"quick", "circle_tuning", "outcomes", "family_batch"}
"""Module fixtures that take over 10 s (a quick benchmark run, a tuning, the field family's runs):
a test that uses one is marked ``slow``."""


def pytest_collection_modifyitems(config, items):
    """Tests that need built FMUs are marked ``build``; tests marked ``sitl`` are skipped, saying why,
    when no ArduPilot SITL is given (tests/helpers/sitl.py)."""
    from tests.helpers.sitl import SKIP_REASON, sitl_folder

    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if _BUILT & fixtures:
            item.add_marker(pytest.mark.build)
        if _SLOW & fixtures:
            item.add_marker(pytest.mark.slow)
    if sitl_folder() is not None:
        return
    skip = pytest.mark.skip(reason=SKIP_REASON)
    for item in items:
        if "sitl" in item.keywords:
            item.add_marker(skip)
