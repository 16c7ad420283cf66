"""What the gateway tracks: a trajectory spec turned into a scenario, and its placement.

A spec is a scenario (a name from ``models/`` or a ``.toml`` path) or an inline reference::

    line [v=V]                          straight line at V m/s (default 0.5)
    arc [v=V] [omega=W | radius=R]      constant curvature: W rad/s CCW (default 0.25), or R m
    route [v=V] [ramp=T]: SEGMENTS      warehouse route, SEGMENTS as in the scenario files:
                                        "line LENGTH_M; arc RADIUS_M ANGLE_DEG; ..." (left > 0)

An inline reference starts at the robot's start pose (no initial tracking error). Placement
maps the scenario's robot start pose onto the vehicle's pose at engagement by one rigid motion
and moves the reference with it, so the vehicle starts with exactly the scenario's initial
tracking error; ``absolute`` placement keeps the scenario's coordinates as local ones.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core import Gains
from ..core.trajectory import Reference
from ..errors import ScenarioError
from ..sim.scenarios import Scenario, load_scenario, scenario_from_dict
from .frames import Pose

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["TrackingPlan", "parse_inline", "make_plan", "place_reference", "gains_from_file"]

_KINDS = ("line", "arc", "route")
_KEYS = {"line": ("v",), "arc": ("v", "omega", "radius"), "route": ("v", "ramp")}


@dataclass(frozen=True)
class TrackingPlan:
    """A scenario to track and the robot start pose its reference is relative to.

    Attributes
    ----------
    scenario : Scenario
        Gains and tracker parameters (``scenario.tracker``, what the AGVTracker FMU gets) and
        the reference parameters.
    start_pose : Pose
        The scenario's robot start pose, in the scenario's frame (m, m, rad).
    """

    scenario: Scenario
    start_pose: Pose

    def reference(self) -> Reference:
        """The reference in the scenario's own frame, starting at t = 0."""
        return self.scenario.make_reference()

    def gains(self) -> Gains:
        return self.scenario.gains()


def _is_inline(spec: str) -> bool:
    head = spec.strip().split(":", 1)[0].split()
    return bool(head) and head[0].lower() in _KINDS


def parse_inline(spec: str) -> dict[str, Any]:
    """The ``[reference]`` table of an inline spec (see the module doc); ValueError if bad."""
    head, colon, segments = spec.strip().partition(":")
    words = head.split()
    kind = words[0].lower()
    options: dict[str, float] = {}
    for word in words[1:]:
        key, eq, value = word.partition("=")
        if not eq or key not in _KEYS[kind]:
            raise ValueError(
                f"trajectory {spec!r}: {word!r} is not an option of {kind!r} "
                f"(expected {', '.join(k + '=NUMBER' for k in _KEYS[kind])})"
            )
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"trajectory {spec!r}: {key}= needs a number, got {value!r}") from None
        if not math.isfinite(number):
            raise ValueError(f"trajectory {spec!r}: {key}= must be finite")
        options[key] = number
    if colon and kind != "route":
        raise ValueError(f"trajectory {spec!r}: only 'route' takes segments after ':'")
    v = options.get("v", 0.5)
    if kind == "line":
        return {"v_ref0": v, "omega_ref0": 0.0}
    if kind == "arc":
        if "omega" in options and "radius" in options:
            raise ValueError(f"trajectory {spec!r}: give omega= or radius=, not both")
        if "radius" in options:
            if options["radius"] == 0.0:
                raise ValueError(f"trajectory {spec!r}: radius= must not be 0")
            return {"v_ref0": v, "omega_ref0": v / options["radius"]}
        return {"v_ref0": v, "omega_ref0": options.get("omega", 0.25)}
    if not segments.strip():
        raise ValueError(f"trajectory {spec!r}: a route needs segments, e.g. 'route: line 4; arc 1 90'")
    return {"v_ref0": v, "route": segments.strip(), "ramp_time": options.get("ramp", 1.0)}


def gains_from_file(path: str | Path) -> dict[str, float]:
    """k1..k4 (and wheel_speed_max when given) of a scenario file's ``[tracker]`` table.

    The file is a full scenario, as the tuner writes it; it is validated as one.
    """
    scenario = load_scenario(Path(path))
    with Path(path).open("rb") as stream:
        given = tomllib.load(stream).get("tracker", {})
    keys = ["k1", "k2", "k3", "k4"] + (["wheel_speed_max"] if "wheel_speed_max" in given else [])
    return {k: float(scenario.tracker[k]) for k in keys}


def make_plan(
    spec: str, gains_file: str | Path | None = None, default_gains: Gains | None = None
) -> TrackingPlan:
    """The plan for a trajectory spec, with the gains of ``gains_file`` when given.

    Without a gains file the gains are ``default_gains`` when given (the gateway passes
    :data:`~agvfmu.core.params.FIELD_GAINS`: a vehicle never runs the scenario's paper gains
    unless they are asked for with ``--gains``), else the scenario's.

    Raises
    ------
    ScenarioError
        For an unknown scenario, a bad inline spec or a bad gains file; the message says why.
    """
    if not spec.strip():
        raise ScenarioError("the trajectory spec is empty")
    try:
        if _is_inline(spec):
            scenario = scenario_from_dict({"name": "inline", "title": spec, "reference": parse_inline(spec)})
        else:
            scenario = load_scenario(spec)
        if gains_file is not None:
            scenario = scenario.replace(tracker=gains_from_file(gains_file))
        elif default_gains is not None:
            scenario = scenario.replace(tracker=dataclasses.asdict(default_gains))
    except ValueError as error:
        raise ScenarioError(str(error)) from None
    start = Pose(*(float(scenario.plant[k]) for k in ("x0", "y0", "theta0")))
    if _is_inline(spec):
        r = scenario.reference
        start = Pose(float(r["x_ref0"]), float(r["y_ref0"]), float(r["theta_ref0"]))
    return TrackingPlan(scenario, start)


def place_reference(reference: Reference, start: Pose, vehicle: Pose, t0: float) -> Reference:
    """The reference moved by the rigid motion that takes ``start`` onto ``vehicle``, from t0.

    Parameters
    ----------
    reference : ConstantCurvature or Route
        In the scenario's frame.
    start : Pose
        The scenario's robot start pose.
    vehicle : Pose
        The vehicle's pose at engagement, in the tracker's frame (from :mod:`.frames`).
    t0 : float
        Reference time of engagement, s: the reference is at its start pose then.
    """
    turn = vehicle.theta - start.theta
    c, s = math.cos(turn), math.sin(turn)
    dx, dy = reference.x0 - start.x, reference.y0 - start.y
    return dataclasses.replace(
        reference,
        x0=vehicle.x + c * dx - s * dy,
        y0=vehicle.y + s * dx + c * dy,
        theta0=reference.theta0 + turn,
        t0=t0,
    )
