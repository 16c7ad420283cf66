"""Vehicle files: a measured vehicle response as TOML, written by ``agvfmu identify``.

A vehicle file holds what the field needs to know of one vehicle::

    name = "rover-7"                  # free text
    source = "agvfmu identify ..."    # how it was made

    [response]   # agvfmu.core.Response: speed_dead_time, speed_lag, accel_max, speed_gain,
                 # yaw_dead_time, yaw_lag, yaw_accel_max, yaw_gain, yaw_full_speed,
                 # turn_radius_min, pose_delay, pose_rate (s, m/s^2, rad/s^2, m/s, m, Hz)
    [plant]      # the nearest AGVPlant options (dead_time, wheel_lag, wheel_accel_max, noise):
                 # what the wheel-level FMU can hold of the response
    [fit]        # how well the fit explains the record: residuals, confidence, duration

``simulate``, ``tune`` and ``gateway`` take one with ``--vehicle FILE``; a scenario includes
one with a top-level ``vehicle = "FILE"`` (relative to the scenario file).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from ..core import PlantOptions, Response, Vehicle
from ..errors import ScenarioError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["VehicleFile", "load_vehicle", "write_vehicle", "RESPONSE_KEYS", "PLANT_KEYS"]

RESPONSE_KEYS = tuple(f.name for f in dataclasses.fields(Response))
PLANT_KEYS = ("dead_time", "wheel_lag", "wheel_accel_max", "noise_position_std", "noise_heading_std")
_TOP_KEYS = ("name", "source")


@dataclass(frozen=True)
class VehicleFile:
    """A vehicle's measured response and the nearest AGVPlant options.

    Attributes
    ----------
    response : Response
    plant : dict of str to float
        AGVPlant options (a subset of :data:`PLANT_KEYS`).
    fit : dict
        The identification's figures of merit (numbers and strings), free-form.
    name, source : str
    """

    response: Response
    plant: Mapping[str, float] = field(default_factory=dict)
    fit: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""
    source: str = ""

    @classmethod
    def from_response(
        cls,
        response: Response,
        vehicle: Vehicle | None = None,
        noise_position_std: float = 0.0,
        noise_heading_std: float = 0.0,
        **extra: Any,
    ) -> VehicleFile:
        """The file for a response, with the AGVPlant options derived from it (see Response.plant_options)."""
        radius = (vehicle or Vehicle()).wheel_radius
        options = response.plant_options(radius)
        plant = {k: getattr(options, k) for k in PLANT_KEYS[:3]}
        plant.update(noise_position_std=noise_position_std, noise_heading_std=noise_heading_std)
        return cls(response, plant, **extra)

    def plant_options(self) -> PlantOptions:
        # a str -> Any mapping: mypy checks a ** mapping's values against every field, and
        # PlantOptions.noise_seed is an int; the keys are PLANT_KEYS, float fields all
        options: dict[str, Any] = dict(self.plant)
        return PlantOptions(**options)


def load_vehicle(path: Path | str) -> VehicleFile:
    """Read a vehicle file.

    Raises
    ------
    ScenarioError
        The file is missing or unreadable, or holds an unknown key or a bad value (named).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"vehicle file not found: {path}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise ScenarioError(f"cannot read vehicle file {path}: {error}") from None
    unknown = sorted(set(data) - {*_TOP_KEYS, "response", "plant", "fit"})
    if unknown:
        raise ScenarioError(f"{path}: unknown key(s) {', '.join(unknown)}")
    if "response" not in data:
        raise ScenarioError(f"{path}: no [response] section (is it a vehicle file?)")
    sections: dict[str, dict[str, Any]] = {}
    for section, allowed in (("response", RESPONSE_KEYS), ("plant", PLANT_KEYS)):
        values = data.get(section, {})
        if not isinstance(values, dict):
            raise ScenarioError(f"{path}: [{section}] must be a table")
        bad = sorted(set(values) - set(allowed))
        if bad:
            raise ScenarioError(f"{path}: unknown key(s) in [{section}]: {', '.join(bad)}")
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"{path}: [{section}] {key} must be a finite number, got {value!r}")
        sections[section] = {k: float(v) for k, v in values.items()}
    try:
        response = Response(**sections["response"])
        PlantOptions(**sections["plant"])
    except ValueError as error:
        raise ScenarioError(f"{path}: {error}") from None
    fit = data.get("fit", {})
    if not isinstance(fit, dict):
        raise ScenarioError(f"{path}: [fit] must be a table")
    return VehicleFile(
        response, sections["plant"], fit, str(data.get("name", "")), str(data.get("source", ""))
    )


def write_vehicle(path: Path | str, vehicle: VehicleFile) -> Path:
    """Write a vehicle file (through a temporary file, so a failed write leaves no half file)."""
    path = Path(path)
    data: dict[str, Any] = {}
    if vehicle.name:
        data["name"] = vehicle.name
    if vehicle.source:
        data["source"] = vehicle.source
    data["response"] = dataclasses.asdict(vehicle.response)
    data["plant"] = dict(vehicle.plant)
    if vehicle.fit:
        data["fit"] = dict(vehicle.fit)
    part = path.with_name(path.name + ".part")
    try:
        part.write_text("# agvfmu vehicle file (see agvfmu.sim.vehiclefile)\n" + tomli_w.dumps(data), "utf-8")
        part.replace(path)
    finally:
        part.unlink(missing_ok=True)
    return path
