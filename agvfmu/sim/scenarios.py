"""Scenarios: data files in ``models/`` (TOML) describing one closed-loop experiment.

A scenario holds the parameters of the three FMUs by their FMU names, so the co-simulation
applies them by name and the in-process simulation builds the same core objects from them::

    name = "paper-circle"
    title = "Paper section 5.2: circle"
    paper_claim = "x, y errors near 0 in about 2 s, theta in nearly 3 s"

    [experiment]       # stop_time (s), step (s)
    [reference]        # AGVReference: x_ref0, y_ref0, theta_ref0, v_ref0, omega_ref0, route, ramp_time
    [vehicle]          # wheel_radius, track_width: shared by tracker and plant
    [tracker]          # AGVTracker: k1..k4, wheel_speed_max
    [plant]            # AGVPlant: x0, y0, theta0, and the PlantOptions fields

Any angle may be given in degrees with a ``_deg`` suffix (``theta_ref0_deg = 90``); this
module converts it, the one place scenario units are converted. Unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core import DiffDrivePlant, Gains, PlantOptions, Vehicle, make_reference
from ..core.trajectory import Reference
from ..errors import ScenarioError
from ..fmi.interface import DEFAULT_EXPERIMENT, PLANT, REFERENCE, TRACKER
from ..paths import models_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Scenario", "load_scenario", "list_scenarios", "scenario_path", "scenario_from_dict", "file_stem"]

_REFERENCE_KEYS = tuple(inspect.signature(make_reference).parameters)
_GAIN_KEYS = tuple(f.name for f in dataclasses.fields(Gains))
_GEOMETRY_KEYS = ("wheel_radius", "track_width")
_TRACKER_KEYS = _GAIN_KEYS + ("wheel_speed_max",)
_PLANT_POSE_KEYS = ("x0", "y0", "theta0")
_OPTION_KEYS = tuple(f.name for f in dataclasses.fields(PlantOptions))
_PLANT_KEYS = _PLANT_POSE_KEYS + _GEOMETRY_KEYS + _OPTION_KEYS
_SECTIONS = {
    "reference": _REFERENCE_KEYS,
    "vehicle": _GEOMETRY_KEYS,
    "tracker": _TRACKER_KEYS,
    "plant": _PLANT_KEYS,
    "experiment": ("stop_time", "step"),
}
_TOP_KEYS = ("name", "title", "paper_claim", "description")


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment: the FMUs' parameters by name, plus its time grid.

    Attributes
    ----------
    name : str
    title : str
    paper_claim : str
        What the paper says of this experiment ("" when it is not the paper's).
    reference, tracker, plant : dict
        Parameters of AGVReference, AGVTracker and AGVPlant, by FMU variable name, SI units.
    stop_time, step : float
        Default experiment, s.
    """

    name: str
    title: str = ""
    paper_claim: str = ""
    reference: Mapping[str, Any] = field(default_factory=dict)
    tracker: Mapping[str, Any] = field(default_factory=dict)
    plant: Mapping[str, Any] = field(default_factory=dict)
    stop_time: float = DEFAULT_EXPERIMENT.stop_time
    step: float = DEFAULT_EXPERIMENT.step_size

    @property
    def slug(self) -> str:
        """The name as a safe file stem: letters, digits, ``.``, ``_``, ``-`` only, never a path.

        Output files are named after it, so a name like ``../../x`` or ``/etc/x`` written in a
        scenario file cannot put them outside the output folder.
        """
        return file_stem(self.name)

    # the core objects, built from the same parameters the FMUs get

    def make_reference(self) -> Reference:
        return make_reference(**self.reference)

    def gains(self) -> Gains:
        return Gains(*(self.tracker[k] for k in _GAIN_KEYS))

    def tracker_vehicle(self) -> Vehicle:
        return Vehicle(*(self.tracker[k] for k in _GEOMETRY_KEYS), self.tracker["wheel_speed_max"])

    def make_plant(self) -> DiffDrivePlant:
        vehicle = Vehicle(*(self.plant[k] for k in _GEOMETRY_KEYS))
        options = PlantOptions(**{k: self.plant[k] for k in _OPTION_KEYS})
        return DiffDrivePlant(*(self.plant[k] for k in _PLANT_POSE_KEYS), vehicle, options)

    def fmu_parameters(self) -> dict[str, dict[str, Any]]:
        """Parameters by FMU model identifier, as the co-simulation master applies them."""
        return {
            "AGVReference": dict(self.reference),
            "AGVTracker": dict(self.tracker),
            "AGVPlant": dict(self.plant),
        }

    def replace(self, **sections: Mapping[str, Any]) -> Scenario:
        """A copy with some parameters changed: ``replace(tracker={"k3": 10.0})``."""
        changes: dict[str, Any] = {}
        for section, values in sections.items():
            if section not in ("reference", "tracker", "plant"):
                raise ScenarioError(f"unknown scenario section {section!r}")
            current = dict(getattr(self, section))
            for key, value in values.items():
                if key not in current:
                    raise ScenarioError(f"[{section}] has no parameter {key!r}")
                current[key] = value
            changes[section] = current
        updated = dataclasses.replace(self, **changes)
        updated.validate()
        return updated

    def validate(self) -> None:
        """Build every core object once, so a bad value fails here, naming its field."""
        try:
            self.make_reference()
            self.gains()
            self.tracker_vehicle()
            self.make_plant()
        except ValueError as error:
            raise ScenarioError(f"scenario {self.name!r}: {error}") from None
        if not (self.step > 0.0 and self.stop_time > 0.0):
            raise ScenarioError(f"scenario {self.name!r}: step and stop_time must be > 0")


def file_stem(name: str) -> str:
    """``name`` reduced to a safe file stem (see :attr:`Scenario.slug`); never empty."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip(".-_")
    return stem[:100] or "scenario"


def _defaults() -> dict[str, dict[str, Any]]:
    """Every section's defaults: the FMUs' declared start values (which come from the core)."""
    tracker = TRACKER.parameter_starts()
    return {
        "reference": REFERENCE.parameter_starts(),
        "vehicle": {k: tracker.pop(k) for k in _GEOMETRY_KEYS},
        "tracker": tracker,
        "plant": {k: v for k, v in PLANT.parameter_starts().items() if k not in _GEOMETRY_KEYS},
    }


def _si_section(section: str, table: Mapping[str, Any], source: str) -> dict[str, Any]:
    allowed = _SECTIONS[section]
    values: dict[str, Any] = {}
    for key, value in table.items():
        name = key[:-4] if key.endswith("_deg") else key
        if name not in allowed:
            raise ScenarioError(
                f"{source}: [{section}] has no parameter {key!r} (known: {', '.join(allowed)})"
            )
        if name in values:
            raise ScenarioError(f"{source}: [{section}] gives {name!r} twice")
        if key.endswith("_deg"):
            if not isinstance(value, (int, float)):
                raise ScenarioError(f"{source}: [{section}] {key} must be a number")
            value = math.radians(value)
        values[name] = value
    return values


def scenario_from_dict(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """A validated Scenario from parsed TOML data."""
    for key in data:
        if key not in _TOP_KEYS and key not in _SECTIONS:
            raise ScenarioError(f"{source}: unknown key or section {key!r}")
    defaults = _defaults()
    sections = {
        name: _si_section(name, data.get(name, {}), source)
        for name in ("reference", "vehicle", "tracker", "plant", "experiment")
    }
    vehicle = {**defaults["vehicle"], **sections["vehicle"]}
    plant_geometry = {k: sections["plant"].pop(k, vehicle[k]) for k in _GEOMETRY_KEYS}
    experiment = sections["experiment"]
    if "name" not in data:
        raise ScenarioError(f"{source}: the scenario has no name")
    scenario = Scenario(
        name=str(data["name"]),
        title=str(data.get("title", "")),
        paper_claim=str(data.get("paper_claim", "")),
        reference={**defaults["reference"], **sections["reference"]},
        tracker={**defaults["tracker"], **vehicle, **sections["tracker"]},
        plant={**defaults["plant"], **plant_geometry, **sections["plant"]},
        stop_time=float(experiment.get("stop_time", DEFAULT_EXPERIMENT.stop_time)),
        step=float(experiment.get("step", DEFAULT_EXPERIMENT.step_size)),
    )
    scenario.validate()
    return scenario


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a scenario given by name (``paper-circle``) or by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.is_file():
        if not candidate.is_file():
            raise ScenarioError(f"scenario file {candidate} does not exist")
        return candidate
    path = models_dir() / f"{name_or_path}.toml"
    if not path.is_file():
        known = ", ".join(list_scenarios()) or "none"
        raise ScenarioError(f"no scenario {str(name_or_path)!r} in {models_dir()} (known: {known})")
    return path


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario by name (from ``models/``) or from a TOML file."""
    path = scenario_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: not valid TOML: {error}") from None
    return scenario_from_dict(data, str(path))


def list_scenarios() -> list[str]:
    """Names of the scenarios in ``models/``."""
    folder = models_dir()
    return sorted(p.stem for p in folder.glob("*.toml")) if folder.is_dir() else []
