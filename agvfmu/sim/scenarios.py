"""Scenarios: data files in ``models/`` (TOML) describing one closed-loop experiment.

A scenario holds the parameters of the three FMUs by their FMU names, so the co-simulation
applies them by name and the in-process simulation builds the same core objects from them::

    name = "paper-circle"
    title = "Paper section 5.2: circle"
    paper_claim = "x, y errors near 0 in about 2 s, theta in nearly 3 s"

    [experiment]       # stop_time (s), step (s)
    [reference]        # AGVReference: x_ref0, y_ref0, theta_ref0, v_ref0, omega_ref0, route, ramp_time
    [vehicle]          # wheel_radius, track_width: shared by tracker and plant
    [tracker]          # AGVTracker: k1..k4, wheel_speed_max; and predict = true (see below)
    [plant]            # AGVPlant: x0, y0, theta0, and the PlantOptions fields
    [response]         # optional: the vehicle's channel response (agvfmu.core.Response fields)
    [[family]]         # optional, for tuning: more responses (Response fields and a name)

Any angle may be given in degrees with a ``_deg`` suffix (``theta_ref0_deg = 90``); this
module converts it, the one place scenario units are converted. Unknown keys are errors.

A vehicle file (:mod:`agvfmu.sim.vehiclefile`) is included with a top-level
``vehicle = "FILE.toml"`` (or ``file = "FILE.toml"`` in the ``[vehicle]`` table, beside the
geometry), relative to the scenario, or by the name of a shipped one (``skid-steer-s8``): its
``[response]`` and its ``[plant]`` options fill in what the scenario does not give (the
scenario's keys win).

Scenarios and vehicles are named as the commands take them: ``paper-circle`` is
``models/paper-circle.toml``, ``laggy-circle`` is ``models/tuning/laggy-circle.toml``,
``skid-steer-s8`` is ``models/vehicles/skid-steer-s8.toml`` (:func:`shipped_scenarios`,
:func:`shipped_vehicles`), from a checkout and from an installed wheel alike; a path to a
``.toml`` file works everywhere. Gains are given all four or none (the defaults).

With a response, the in-process and batch plants are the channel model
(:class:`~agvfmu.sim.rover.RoverPlant` and its batch twin); the co-simulation's AGVPlant gets
the nearest wheel options, which the vehicle file's ``[plant]`` holds. ``predict = true`` in
``[tracker]`` is the tracker's delay prediction (:class:`~agvfmu.sim.rover.TrackerPrediction`),
with the response as its model (or, without one, the response of the plant's options).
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

from ..core import DiffDrivePlant, Gains, PlantOptions, Response, Vehicle, make_reference
from ..core.trajectory import Reference
from ..errors import ScenarioError
from ..fmi.interface import DEFAULT_EXPERIMENT, PLANT, REFERENCE, TRACKER
from ..paths import models_dir
from .rover import RoverPlant, TrackerPrediction
from .vehiclefile import RESPONSE_KEYS, VehicleFile, load_vehicle

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "Scenario",
    "FamilyMember",
    "load_scenario",
    "list_scenarios",
    "shipped_scenarios",
    "shipped_vehicles",
    "scenario_path",
    "vehicle_path",
    "scenario_from_dict",
    "file_stem",
]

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
_OPTIONAL_SECTIONS = ("response", "family")


@dataclass(frozen=True)
class FamilyMember:
    """One vehicle response of a tuning family.

    Attributes
    ----------
    name : str
    response : Response
    """

    name: str
    response: Response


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
    response : Response or None
        The vehicle's channel response; None: the plant is AGVPlant's wheel model.
    predict : bool
        The tracker predicts the pose over the vehicle's delay (``[tracker] predict``).
    family : tuple of FamilyMember
        Vehicle responses a tuning costs each candidate over (``[[family]]``); empty: the
        scenario's own plant only.
    vehicle_file : str
        The vehicle file the scenario includes ("" for none), as given.
    """

    name: str
    title: str = ""
    paper_claim: str = ""
    reference: Mapping[str, Any] = field(default_factory=dict)
    tracker: Mapping[str, Any] = field(default_factory=dict)
    plant: Mapping[str, Any] = field(default_factory=dict)
    stop_time: float = DEFAULT_EXPERIMENT.stop_time
    step: float = DEFAULT_EXPERIMENT.step_size
    response: Response | None = None
    predict: bool = False
    family: tuple[FamilyMember, ...] = ()
    vehicle_file: str = ""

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
        wheel_radius, track_width = (self.tracker[k] for k in _GEOMETRY_KEYS)
        return Vehicle(wheel_radius, track_width, self.tracker["wheel_speed_max"])

    def plant_vehicle(self) -> Vehicle:
        """The plant's wheel radius and track width."""
        return Vehicle(*(self.plant[k] for k in _GEOMETRY_KEYS))

    def plant_options(self) -> PlantOptions:
        return PlantOptions(**{k: self.plant[k] for k in _OPTION_KEYS})

    def make_plant(self) -> DiffDrivePlant | RoverPlant:
        """The in-process plant: AGVPlant's wheel model, or the channel model with a response."""
        x0, y0, theta0 = (self.plant[k] for k in _PLANT_POSE_KEYS)
        if self.response is not None:
            return RoverPlant(x0, y0, theta0, self.plant_vehicle(), self.plant_options(), self.response)
        return DiffDrivePlant(x0, y0, theta0, self.plant_vehicle(), self.plant_options())

    def predictor_response(self) -> Response:
        """The predictor's model of the vehicle: the response, else the plant options' own."""
        if self.response is not None:
            return self.response
        return Response.from_plant(self.plant_options(), float(self.plant["wheel_radius"]))

    def make_prediction(self) -> TrackerPrediction:
        """The tracker's delay prediction for this scenario (whether or not :attr:`predict` is set)."""
        return TrackerPrediction(
            self.predictor_response(), self.tracker_vehicle(), self.plant["v0"], self.plant["omega0"]
        )

    def with_vehicle(self, vehicle: VehicleFile, source: str = "") -> Scenario:
        """A copy driving the vehicle of a vehicle file: its response, its AGVPlant options (they win)."""
        updated = dataclasses.replace(
            self,
            response=vehicle.response,
            plant={**self.plant, **vehicle.plant},
            vehicle_file=source or self.vehicle_file,
        )
        updated.validate()
        return updated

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


def _numbers(table: Any, allowed: tuple[str, ...], where: str) -> dict[str, float]:
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{where} must be a table")
    values: dict[str, float] = {}
    for key, value in table.items():
        if key not in allowed:
            raise ScenarioError(f"{where} has no parameter {key!r} (known: {', '.join(allowed)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where} {key} must be a number, got {value!r}")
        values[key] = float(value)
    return values


def _response(values: Mapping[str, float], where: str) -> Response:
    try:
        return Response(**values)
    except ValueError as error:
        raise ScenarioError(f"{where}: {error}") from None


def _family(data: Any, source: str) -> tuple[FamilyMember, ...]:
    if not isinstance(data, list) or not all(isinstance(t, Mapping) for t in data):
        raise ScenarioError(f"{source}: family must be a list of tables ([[family]])")
    members = []
    for i, table in enumerate(data):
        where = f"{source}: [[family]] #{i + 1}"
        fields = dict(table)
        name = str(fields.pop("name", f"member-{i + 1}"))
        members.append(FamilyMember(name, _response(_numbers(fields, RESPONSE_KEYS, where), where)))
    return tuple(members)


def _included_vehicle(
    data: Mapping[str, Any], source: str, base: Path | None
) -> tuple[str, VehicleFile | None]:
    """The vehicle file a scenario includes (``vehicle = "F"`` or ``[vehicle] file = "F"``)."""
    given = data.get("vehicle")
    if isinstance(given, Mapping):
        given = given.get("file")
    if given is None:
        return "", None
    if not isinstance(given, str) or not given:
        raise ScenarioError(f"{source}: vehicle must be the path of a vehicle file, got {given!r}")
    path = Path(given)
    if not path.is_absolute() and base is not None:
        path = base / path
    if not path.exists() and given in shipped_vehicles():
        path = shipped_vehicles()[given]
    return given, load_vehicle(path)


def scenario_from_dict(
    data: Mapping[str, Any], source: str = "<scenario>", base: Path | None = None
) -> Scenario:
    """A validated Scenario from parsed TOML data (``base``: the folder a vehicle file is relative to)."""
    for key in data:
        if key not in _TOP_KEYS and key not in _SECTIONS and key not in _OPTIONAL_SECTIONS:
            raise ScenarioError(f"{source}: unknown key or section {key!r}")
    vehicle_path, vehicle_file = _included_vehicle(data, source, base)
    geometry = data.get("vehicle", {})
    geometry = {k: v for k, v in geometry.items() if k != "file"} if isinstance(geometry, Mapping) else {}
    tracker_table = dict(data.get("tracker", {}))
    predict = tracker_table.pop("predict", False)
    if not isinstance(predict, bool):
        raise ScenarioError(f"{source}: [tracker] predict must be true or false, got {predict!r}")
    tables = {**data, "vehicle": geometry, "tracker": tracker_table}
    defaults = _defaults()
    sections = {
        name: _si_section(name, tables.get(name, {}), source)
        for name in ("reference", "vehicle", "tracker", "plant", "experiment")
    }
    vehicle = {**defaults["vehicle"], **sections["vehicle"]}
    plant_geometry = {k: sections["plant"].pop(k, vehicle[k]) for k in _GEOMETRY_KEYS}
    experiment = sections["experiment"]
    if "name" not in data:
        raise ScenarioError(f"{source}: the scenario has no name")
    response_fields: dict[str, float] = {}
    if vehicle_file is not None:
        response_fields = {k: getattr(vehicle_file.response, k) for k in RESPONSE_KEYS}
    has_response = vehicle_file is not None or "response" in data
    response_fields.update(_numbers(data.get("response", {}), RESPONSE_KEYS, f"{source}: [response]"))
    response = _response(response_fields, f"{source}: [response]") if has_response else None
    included_plant = dict(vehicle_file.plant) if vehicle_file is not None else {}
    scenario = Scenario(
        name=str(data["name"]),
        title=str(data.get("title", "")),
        paper_claim=str(data.get("paper_claim", "")),
        reference={**defaults["reference"], **sections["reference"]},
        tracker={**defaults["tracker"], **vehicle, **sections["tracker"]},
        plant={**defaults["plant"], **plant_geometry, **included_plant, **sections["plant"]},
        stop_time=float(experiment.get("stop_time", DEFAULT_EXPERIMENT.stop_time)),
        step=float(experiment.get("step", DEFAULT_EXPERIMENT.step_size)),
        response=response,
        predict=predict,
        family=_family(data["family"], source) if "family" in data else (),
        vehicle_file=vehicle_path,
    )
    scenario.validate()
    given = [k for k in _GAIN_KEYS if k in sections["tracker"]]
    if given and len(given) < len(_GAIN_KEYS):
        missing = [k for k in _GAIN_KEYS if k not in given]
        default_gains = ", ".join(f"{k} = {defaults['tracker'][k]:g}" for k in _GAIN_KEYS)
        raise ScenarioError(
            f"{source}: [tracker] gives {', '.join(given)} but not {', '.join(missing)}: give all four "
            f"gains, or none for the defaults ({default_gains})"
        )
    return scenario


_GROUPS = {"": "scenarios", "tuning": "tuning examples"}
"""Folders of ``models/`` whose ``*.toml`` are scenarios, and what they hold."""


def shipped_scenarios() -> dict[str, Path]:
    """Every scenario shipped in ``models/`` (and ``models/tuning/``) by the name commands take."""
    found: dict[str, Path] = {}
    for folder in _GROUPS:
        where = models_dir() / folder
        for path in sorted(where.glob("*.toml")) if where.is_dir() else ():
            found.setdefault(path.stem, path)  # models/ wins over models/tuning/
    return found


def shipped_vehicles() -> dict[str, Path]:
    """Every vehicle file shipped in ``models/vehicles/``, by the name ``--vehicle`` takes."""
    where = models_dir() / "vehicles"
    return {p.stem: p for p in sorted(where.glob("*.toml"))} if where.is_dir() else {}


def _binary(path: Path) -> bool:
    try:
        with path.open("rb") as stream:
            head = stream.read(4096)
    except OSError:
        return False
    if head.startswith(b"PK\x03\x04"):
        return True
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as error:
        return error.start < len(head) - 4  # not a multi-byte character cut at the end
    return b"\x00" in head


def _existing_file(path: Path, what: str) -> Path:
    if path.is_dir():
        raise ScenarioError(f"{path}: is a folder, not a {what} file (TOML)")
    if not path.is_file():
        raise ScenarioError(f"{what} file {path} does not exist")
    if _binary(path):
        kind = "an FMU or SSP package (a zip archive)" if path.read_bytes()[:4] == b"PK\x03\x04" else "binary"
        raise ScenarioError(f"{path}: not a {what} file (TOML text): it is {kind}")
    return path


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a scenario given by name (``paper-circle``, ``laggy-circle``) or by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return _existing_file(candidate, "scenario")
    path = shipped_scenarios().get(str(name_or_path))
    if path is None:
        known = ", ".join(shipped_scenarios()) or "none"
        raise ScenarioError(f"no scenario {str(name_or_path)!r} in {models_dir()} (known: {known})")
    return path


def vehicle_path(name_or_path: str | Path) -> Path:
    """The vehicle file given by name (``skid-steer-s8``, shipped in ``models/vehicles``) or by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return _existing_file(candidate, "vehicle")
    path = shipped_vehicles().get(str(name_or_path))
    if path is None:
        known = ", ".join(shipped_vehicles()) or "none"
        raise ScenarioError(
            f"no vehicle file {str(name_or_path)!r} (not a file, nor a vehicle in "
            f"{models_dir() / 'vehicles'}: {known})"
        )
    return path


def _duplicate_vehicle(text: str) -> bool:
    """``vehicle = "FILE"`` and a ``[vehicle]`` table in one file (TOML refuses it, obscurely)."""
    top = re.search(r"(?m)^\s*vehicle\s*=", text.split("\n[", 1)[0] if not text.startswith("[") else "")
    return bool(top) and bool(re.search(r"(?m)^\s*\[\s*vehicle\s*\]", text))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario by name (see :func:`shipped_scenarios`) or from a TOML file."""
    path = scenario_path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a scenario file (not UTF-8 text)") from None
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read it ({error.strerror or error})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        if _duplicate_vehicle(text):
            raise ScenarioError(
                f"{path}: gives vehicle twice, as a file (vehicle = ...) and as a [vehicle] table: "
                'put the file in the table (file = "...", beside wheel_radius and track_width)'
            ) from None
        raise ScenarioError(f"{path}: not valid TOML: {error}") from None
    return scenario_from_dict(data, str(path), path.parent)


def list_scenarios() -> list[str]:
    """Names of the scenarios in ``models/`` itself (the paper's and the extras; not the tuning examples)."""
    folder = models_dir()
    return sorted(p.stem for p in folder.glob("*.toml")) if folder.is_dir() else []
