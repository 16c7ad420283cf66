"""Where the project's folders are: the FMU sources, the scenarios, the default build folder.

From a checkout (``pip install -e .``) ``fmu_src/`` and ``models/`` sit beside the package; an
installed wheel carries the same folders inside the package (``agvfmu/fmu_src``,
``agvfmu/models``), so both work the same. ``AGVFMU_MODELS`` overrides where scenarios are
looked up.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["project_root", "fmu_source_dir", "models_dir", "default_build_dir", "in_checkout"]

_PACKAGE = Path(__file__).resolve().parent


def project_root() -> Path:
    """The checkout's top folder (the one holding pyproject.toml), whether or not it exists."""
    return _PACKAGE.parent


def in_checkout() -> bool:
    """True when agvfmu runs from its source tree rather than from an installed wheel."""
    root = project_root()
    return (root / "pyproject.toml").is_file() and (root / "fmu_src").is_dir()


def _shipped(name: str) -> Path:
    inside = _PACKAGE / name  # an installed wheel carries it inside the package
    return inside if inside.is_dir() else project_root() / name


def fmu_source_dir() -> Path:
    """The slave scripts the FMUs are built from."""
    return _shipped("fmu_src")


def models_dir() -> Path:
    """The scenarios (``*.toml``) and the SSP package text."""
    override = os.environ.get("AGVFMU_MODELS")
    return Path(override) if override else _shipped("models")


def default_build_dir() -> Path:
    """``build/`` of the checkout, or ``./build`` for an installed agvfmu."""
    return project_root() / "build" if in_checkout() else Path.cwd() / "build"
