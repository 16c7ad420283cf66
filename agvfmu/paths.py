"""Where the project's folders are: the FMU sources, the scenarios, the default build folder.

agvfmu is used from its checkout (``pip install -e .``): ``fmu_src/`` and ``models/`` sit
beside the package. ``AGVFMU_MODELS`` overrides where scenarios are looked up.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["project_root", "fmu_source_dir", "models_dir", "default_build_dir"]


def project_root() -> Path:
    return Path(__file__).resolve().parent.parent


def fmu_source_dir() -> Path:
    return project_root() / "fmu_src"


def models_dir() -> Path:
    override = os.environ.get("AGVFMU_MODELS")
    return Path(override) if override else project_root() / "models"


def default_build_dir() -> Path:
    return project_root() / "build"
