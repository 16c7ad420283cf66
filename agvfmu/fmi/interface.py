"""The three FMU interfaces, declared once: every variable's name, causality, variability,
unit, bounds, start value, description and dependencies.

Everything that names an FMU variable reads it from here: the pythonfmu slaves in
``fmu_src/`` (which register exactly these variables, in this order, so the value references
follow it), the build that completes pythonfmu's model description and writes each FMU's
documentation, the native code generator, the co-simulation master, the SSP writer, the
scenario defaults and the MAVLink gateway's FMU path.

Start values come from the core's own defaults (:data:`agvfmu.core.DEFAULT_GAINS`,
:class:`agvfmu.core.Vehicle`, :class:`agvfmu.core.PlantOptions`,
:func:`agvfmu.core.make_reference`), so a default is written in one place.

This module is carried inside every pythonfmu FMU: it imports the standard library and the
core only.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass
from typing import Any

from ..core import (
    DEFAULT_GAINS,
    PlantOptions,
    TrackerOutput,
    Vehicle,
    format_route,
    make_reference,
    parse_route,
    route_from_table,
    route_table,
)
from ..core.trajectory import Segment

__all__ = [
    "UNITS",
    "DECLARED_TYPES",
    "VariableSpec",
    "Experiment",
    "FmuInterface",
    "DEFAULT_EXPERIMENT",
    "REFERENCE_SIGNALS",
    "POSE_SIGNALS",
    "WHEEL_SIGNALS",
    "TRACKER",
    "PLANT",
    "REFERENCE",
    "INTERFACES",
    "CONNECTIONS",
    "FIRST_VALUE_REFERENCE",
    "TIME_VALUE_REFERENCE",
    "ROUTE_TABLE_ROWS",
    "ROUTE_TABLE_COLUMNS",
    "route_table_values",
    "route_of_values",
    "route_text",
]

FIRST_VALUE_REFERENCE = 1
"""The value reference of each FMU's first variable; the others follow in declaration order.

Not 0: some hosts take value references for 1-based indices (OMSimulator refused an FMI 3.0
dependency on value reference 0), and FMI 3.0 gives 0 to ``time``, as the Reference FMUs do.
"""
TIME_VALUE_REFERENCE = 0
"""The value reference of the independent variable ``time`` of the FMI 3.0 FMUs."""

UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "s": {"s": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s2": {"rad": 1, "s": -2},
    "1": {},
    "1/s": {"s": -1},
    "1/m2": {"m": -2},
}
"""Unit name -> SI base-unit exponents (the BaseUnit attributes of FMI 2.0 and SSP)."""

DECLARED_TYPES: dict[str, tuple[str, str]] = {
    "Position": ("Length", "m"),
    "Length": ("Length", "m"),
    "Angle": ("Angle", "rad"),
    "Velocity": ("Velocity", "m/s"),
    "AngularVelocity": ("AngularVelocity", "rad/s"),
    "Acceleration": ("Acceleration", "m/s2"),
    "AngularAcceleration": ("AngularAcceleration", "rad/s2"),
    "Time": ("Time", "s"),
    "DimensionlessGain": ("Gain", "1"),
    "RateGain": ("Gain", "1/s"),
    "InverseAreaGain": ("Gain", "1/m2"),
}
"""Declared type name -> (quantity, unit)."""

_CAUSALITIES = ("input", "output", "parameter")
_TYPES = ("Real", "Integer", "Boolean", "String")


@dataclass(frozen=True)
class VariableSpec:
    """One FMU variable.

    Attributes
    ----------
    name : str
        Flat name with the quantity in it (``x_ref``, ``omega_left``).
    type : str
        ``Real``, ``Integer``, ``Boolean`` or ``String``.
    causality : str
        ``input``, ``output`` or ``parameter``.
    description : str
        One line for tools and the documentation.
    declared_type : str or None
        Key of :data:`DECLARED_TYPES`; required for a Real (it gives the unit).
    start : Any
        Start value of inputs and parameters (None for outputs).
    min, max : float or None
        Bounds written to the model description (inclusive, as FMI defines them).
    depends_on : tuple of str
        For an output: the inputs it depends on directly (ModelStructure/Outputs).
    initial_depends_on : tuple of str
        For an output: the inputs and parameters its initial value depends on
        (ModelStructure/InitialUnknowns).
    array : str or None
        The FMI 3.0 array this scalar is an element of (its elements are declared one after
        the other, from 1); None for a scalar. FMI 2.0 has no arrays: the elements are scalars.
    encodes : str or None
        The parameter this one is a numeric encoding of (the route table encodes ``route``):
        a scenario sets the encoded parameter, a host that cannot set it sets these.
    """

    name: str
    type: str
    causality: str
    description: str
    declared_type: str | None = None
    start: Any = None
    min: float | None = None
    max: float | None = None
    depends_on: tuple[str, ...] = ()
    initial_depends_on: tuple[str, ...] = ()
    array: str | None = None
    encodes: str | None = None

    def __post_init__(self) -> None:
        if self.type not in _TYPES or self.causality not in _CAUSALITIES:
            raise ValueError(f"{self.name}: type {self.type!r} or causality {self.causality!r} unknown")
        if self.type == "Real" and self.declared_type not in DECLARED_TYPES:
            raise ValueError(f"{self.name}: a Real needs a declared type with a unit")
        if (self.start is None) != (self.causality == "output"):
            raise ValueError(f"{self.name}: inputs and parameters have a start value, outputs none")

    @property
    def unit(self) -> str | None:
        return DECLARED_TYPES[self.declared_type][1] if self.declared_type else None

    @property
    def variability(self) -> str:
        """``fixed`` for parameters; ``continuous`` for Reals, ``discrete`` for the rest."""
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"

    @property
    def initial(self) -> str | None:
        if self.causality == "parameter":
            return "exact"
        if self.causality == "output":
            return "calculated"
        return None


@dataclass(frozen=True)
class Experiment:
    """A default experiment: start and stop time and communication step, s."""

    start_time: float
    stop_time: float
    step_size: float


DEFAULT_EXPERIMENT = Experiment(start_time=0.0, stop_time=20.0, step_size=0.01)
"""Every FMU's DefaultExperiment, the SSP package's, and a scenario's when it gives none."""


@dataclass(frozen=True)
class FmuInterface:
    """The variables of one FMU, in registration order (which numbers the value references)."""

    model_identifier: str
    description: str
    variables: tuple[VariableSpec, ...]
    default_experiment: Experiment = DEFAULT_EXPERIMENT

    def __post_init__(self) -> None:
        names = [v.name for v in self.variables]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.model_identifier}: a variable is declared twice")
        for spec in self.variables:
            unknown = set(spec.depends_on + spec.initial_depends_on) - set(names)
            if unknown:
                raise ValueError(
                    f"{self.model_identifier}.{spec.name} depends on undeclared {sorted(unknown)}"
                )

    def __getitem__(self, name: str) -> VariableSpec:
        for spec in self.variables:
            if spec.name == name:
                return spec
        raise KeyError(f"{self.model_identifier} has no variable {name!r}")

    def names(self, causality: str, type: str | None = None) -> tuple[str, ...]:
        """Names of the variables of one causality (and type), in declaration order."""
        return tuple(
            v.name for v in self.variables if v.causality == causality and (type is None or v.type == type)
        )

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.names("input")

    @property
    def parameters(self) -> tuple[str, ...]:
        return self.names("parameter")

    @property
    def outputs(self) -> tuple[str, ...]:
        return self.names("output")

    def parameter_starts(self) -> dict[str, Any]:
        """Parameter name -> start value, of the parameters a scenario sets.

        The numeric encodings of another parameter (the route table) are left out: a scenario
        sets ``route``, and :func:`route_table_values` writes the table where a host needs it.
        """
        return {v.name: v.start for v in self.variables if v.causality == "parameter" and v.encodes is None}

    def value_reference(self, name: str) -> int:
        """The value reference of a variable: its position from :data:`FIRST_VALUE_REFERENCE`."""
        for position, spec in enumerate(self.variables):
            if spec.name == name:
                return position + FIRST_VALUE_REFERENCE
        raise KeyError(f"{self.model_identifier} has no variable {name!r}")


# -- the signals that join the three FMUs -------------------------------------------------

_SIGNAL_TYPES = {
    "x_ref": "Position", "y_ref": "Position", "theta_ref": "Angle", "v_ref": "Velocity",
    "omega_ref": "AngularVelocity", "dv_ref": "Acceleration", "domega_ref": "AngularAcceleration",
    "x": "Position", "y": "Position", "theta": "Angle",
    "omega_left": "AngularVelocity", "omega_right": "AngularVelocity",
}  # fmt: skip

REFERENCE_SIGNALS = ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
"""AGVReference's outputs, AGVTracker's first inputs."""
POSE_SIGNALS = ("x", "y", "theta")
"""AGVPlant's measured pose, AGVTracker's last inputs."""
WHEEL_SIGNALS = ("omega_left", "omega_right")
"""AGVTracker's wheel-speed commands, AGVPlant's inputs."""


def _signal(
    name: str, causality: str, description: str, initial_depends_on: tuple[str, ...] = ()
) -> VariableSpec:
    start = 0.0 if causality == "input" else None
    declared_type = _SIGNAL_TYPES[name]
    return VariableSpec(
        name, "Real", causality, description, declared_type, start, initial_depends_on=initial_depends_on
    )


def _parameter(
    name: str, declared_type: str | None, start: Any, description: str, **bounds: Any
) -> VariableSpec:
    kind = {bool: "Boolean", int: "Integer", str: "String"}.get(type(start), "Real")
    return VariableSpec(name, kind, "parameter", description, declared_type, start, **bounds)


_VEHICLE = Vehicle()
_POSITIVE = 1e-9  # written as min: FMI bounds are inclusive, and these must be > 0


def _geometry() -> tuple[VariableSpec, ...]:
    return (
        _parameter("wheel_radius", "Length", _VEHICLE.wheel_radius, "Wheel radius r (> 0)", min=_POSITIVE),
        _parameter(
            "track_width",
            "Length",
            _VEHICLE.track_width,
            "Track width b, distance between the wheels (> 0)",
            min=_POSITIVE,
        ),
    )


# -- AGVTracker -----------------------------------------------------------------------------

_TRACKER_INPUTS = REFERENCE_SIGNALS + POSE_SIGNALS
_GAINS = ("k1", "k2", "k3", "k4")
_TRACKER_GEOMETRY = ("wheel_radius", "track_width", "wheel_speed_max")
_ERROR_INPUTS = ("x_ref", "y_ref", "x", "y", "theta")
_OMEGA_INPUTS = _ERROR_INPUTS + ("theta_ref", "v_ref", "omega_ref")
_GAIN_DOC = {
    "k1": ("DimensionlessGain", "Gain k1 of the virtual error xbar_e (> 0)"),
    "k2": ("RateGain", "Gain k2: convergence rate of xbar_e (> 0)"),
    "k3": ("InverseAreaGain", "Gain k3: weight of y_e in the yaw-rate law (> 0)"),
    "k4": ("RateGain", "Gain k4: heading-error feedback (> 0)"),
}


def _tracker_output(
    name: str, declared_type: str, description: str, inputs: tuple[str, ...], parameters: tuple[str, ...]
) -> VariableSpec:
    return VariableSpec(
        name,
        "Real",
        "output",
        description,
        declared_type,
        depends_on=inputs,
        initial_depends_on=inputs + parameters,
    )


TRACKER = FmuInterface(
    "AGVTracker",
    "Backstepping, Lyapunov-based time-varying feedback law for differential-drive AGVs: "
    "reference pose and velocities and measured pose in, wheel speeds out.",
    (
        _signal("x_ref", "input", "Reference position x in the world frame"),
        _signal("y_ref", "input", "Reference position y in the world frame"),
        _signal("theta_ref", "input", "Reference heading, counter-clockwise from +x (any multiple of 2 pi)"),
        _signal("v_ref", "input", "Reference forward speed v_r"),
        _signal("omega_ref", "input", "Reference yaw rate omega_r (counter-clockwise positive)"),
        _signal("dv_ref", "input", "Time derivative of v_r (0 if unknown)"),
        _signal("domega_ref", "input", "Time derivative of omega_r (0 if unknown)"),
        _signal("x", "input", "Measured position x in the world frame"),
        _signal("y", "input", "Measured position y in the world frame"),
        _signal("theta", "input", "Measured heading, counter-clockwise from +x (any multiple of 2 pi)"),
        *(
            _parameter(k, _GAIN_DOC[k][0], getattr(DEFAULT_GAINS, k), _GAIN_DOC[k][1], min=_POSITIVE)
            for k in _GAINS
        ),
        *_geometry(),
        _parameter(
            "wheel_speed_max",
            "AngularVelocity",
            _VEHICLE.wheel_speed_max,
            "Wheel-speed limit; both wheels scaled by one factor (0 = none)",
            min=0.0,
        ),
        _tracker_output(
            "omega_left",
            "AngularVelocity",
            "Left wheel speed command (after the wheel-speed limit)",
            _TRACKER_INPUTS,
            _GAINS + _TRACKER_GEOMETRY,
        ),
        _tracker_output(
            "omega_right",
            "AngularVelocity",
            "Right wheel speed command (after the wheel-speed limit)",
            _TRACKER_INPUTS,
            _GAINS + _TRACKER_GEOMETRY,
        ),
        _tracker_output(
            "v_cmd", "Velocity", "Forward speed the law asks for (before the limit)", _TRACKER_INPUTS, _GAINS
        ),
        _tracker_output(
            "omega_cmd",
            "AngularVelocity",
            "Yaw rate the law asks for (before the limit)",
            _OMEGA_INPUTS,
            ("k3", "k4"),
        ),
        _tracker_output(
            "x_e", "Position", "Tracking error ahead of the robot (robot frame)", _ERROR_INPUTS, ()
        ),
        _tracker_output(
            "y_e", "Position", "Tracking error to the left of the robot (robot frame)", _ERROR_INPUTS, ()
        ),
        _tracker_output(
            "theta_e",
            "Angle",
            "Heading error wrap(theta_ref - theta) in (-pi, pi]",
            ("theta_ref", "theta"),
            (),
        ),
        VariableSpec(
            "saturated",
            "Boolean",
            "output",
            "True when the wheel-speed limit scaled this command",
            depends_on=_TRACKER_INPUTS,
            initial_depends_on=_TRACKER_INPUTS + _GAINS + _TRACKER_GEOMETRY,
        ),
    ),
)
"""AGVTracker: its outputs are :class:`agvfmu.core.TrackerOutput`'s fields, in that order."""

# -- AGVPlant -------------------------------------------------------------------------------

_OPTIONS = PlantOptions()
_OPTION_DOC = {
    "wheel_speed_max": ("AngularVelocity", "Motor limit, each wheel clipped to +-limit (0 = none)", 0.0),
    "wheel_accel_max": ("AngularAcceleration", "Wheel angular acceleration limit (0 = none)", 0.0),
    "wheel_lag": ("Time", "Time constant of the first-order wheel-speed lag (0 = none)", 0.0),
    "dead_time": ("Time", "Delay between a wheel command and its action (0 = none)", 0.0),
    "v0": ("Velocity", "Initial forward speed (initial wheel speeds)", None),
    "omega0": ("AngularVelocity", "Initial yaw rate (initial wheel speeds)", None),
    "noise_position_std": ("Position", "Std. deviation of the noise on measured x and y", 0.0),
    "noise_heading_std": ("Angle", "Std. deviation of the noise on measured theta", 0.0),
    "noise_seed": (None, "Seed of the measurement-noise generator", 0),
    "internal_step": ("Time", "Largest internal step when wheel dynamics are on", _POSITIVE),
}
_NOISE = ("noise_position_std", "noise_heading_std", "noise_seed")
_WHEELS0 = ("v0", "omega0", "wheel_radius", "track_width")


def _plant_output(
    name: str, declared_type: str, description: str, parameters: tuple[str, ...]
) -> VariableSpec:
    return VariableSpec(name, "Real", "output", description, declared_type, initial_depends_on=parameters)


PLANT = FmuInterface(
    "AGVPlant",
    "Differential-drive AGV: wheel speeds in, pose and body velocity out; exact arc per step "
    "for a zero-order-hold input, optional dead time, lag, limits and measurement noise.",
    (
        _signal("omega_left", "input", "Left wheel speed command"),
        _signal("omega_right", "input", "Right wheel speed command"),
        _parameter("x0", "Position", 0.0, "Initial position x"),
        _parameter("y0", "Position", 0.0, "Initial position y"),
        _parameter("theta0", "Angle", 0.0, "Initial heading, counter-clockwise from +x"),
        *_geometry(),
        *(
            _parameter(
                f.name,
                _OPTION_DOC[f.name][0],
                getattr(_OPTIONS, f.name),
                _OPTION_DOC[f.name][1],
                min=_OPTION_DOC[f.name][2],
            )
            for f in dataclasses.fields(PlantOptions)
        ),
        _plant_output("x", "Position", "Measured position x (true position plus noise)", ("x0",) + _NOISE),
        _plant_output("y", "Position", "Measured position y (true position plus noise)", ("y0",) + _NOISE),
        _plant_output(
            "theta", "Angle", "Measured heading, integrated (not wrapped), plus noise", ("theta0",) + _NOISE
        ),
        _plant_output("v", "Velocity", "Forward speed of the wheels' current speeds", _WHEELS0),
        _plant_output("omega", "AngularVelocity", "Yaw rate of the wheels' current speeds", _WHEELS0),
    ),
)
"""AGVPlant: its parameters after the geometry are :class:`agvfmu.core.PlantOptions`' fields."""

# -- AGVReference ---------------------------------------------------------------------------

_ROUTE_DEFAULTS = {
    name: p.default for name, p in inspect.signature(make_reference).parameters.items()
    if p.default is not inspect.Parameter.empty
}  # fmt: skip
ROUTE_TABLE_ROWS = 16
"""Rows of AGVReference's numeric route table: the longest route a host can set without a String."""
ROUTE_TABLE_COLUMNS = ("route_length", "route_radius", "route_angle")
"""The table's columns, each a parameter per row (``route_length_1`` ...), an FMI 3.0 array."""
_COLUMN_DOC = {
    "route_length": ("Length", "length of a line segment (0 for an arc or an unused row)"),
    "route_radius": ("Length", "radius of an arc segment (0 for a line or an unused row)"),
    "route_angle": ("Angle", "turn of an arc segment, left > 0 (0 for a line or an unused row)"),
}
_TABLE = tuple(f"{column}_{row}" for column in ROUTE_TABLE_COLUMNS for row in range(1, ROUTE_TABLE_ROWS + 1))
_REFERENCE_PARAMETERS = (
    "x_ref0",
    "y_ref0",
    "theta_ref0",
    "v_ref0",
    "omega_ref0",
    "route",
    "ramp_time",
) + _TABLE


def route_table_values(route: str) -> dict[str, float]:
    """A route string as AGVReference's table parameters: name -> value, the used rows only.

    The unused rows keep their start value, 0. Raises ValueError for a bad route or one of more
    than :data:`ROUTE_TABLE_ROWS` segments.
    """
    segments = parse_route(route) if route.strip() else ()
    columns = route_table(segments, ROUTE_TABLE_ROWS)
    return {
        f"{column}_{row}": float(values[row - 1])
        for column, values in zip(ROUTE_TABLE_COLUMNS, columns, strict=True)
        for row in range(1, len(segments) + 1)
    }


def route_of_values(values: Any) -> tuple[Segment, ...]:
    """The segments AGVReference's table parameters in ``values`` (a mapping by name) describe.

    Absent rows are 0 (unused); () when the table is empty.
    """
    columns = [
        tuple(float(values.get(f"{column}_{row}", 0.0)) for row in range(1, ROUTE_TABLE_ROWS + 1))
        for column in ROUTE_TABLE_COLUMNS
    ]
    return route_from_table(columns[0], columns[1], columns[2])


def route_text(values: Any) -> str:
    """The route string of AGVReference's table parameters ("" for an empty table)."""
    segments = route_of_values(values)
    return format_route(segments) if segments else ""


def _table_parameters() -> tuple[VariableSpec, ...]:
    specs = []
    for column in ROUTE_TABLE_COLUMNS:
        declared_type, text = _COLUMN_DOC[column]
        bounds = {} if column == "route_angle" else {"min": 0.0}
        for row in range(1, ROUTE_TABLE_ROWS + 1):
            element = _parameter(
                f"{column}_{row}", declared_type, 0.0, f"Route table row {row}: {text}", **bounds
            )
            specs.append(
                dataclasses.replace(
                    element,
                    array=column,
                    encodes="route",
                )
            )
    return tuple(specs)


def _reference_output(name: str, description: str) -> VariableSpec:
    return _signal(name, "output", description, initial_depends_on=_REFERENCE_PARAMETERS)


REFERENCE = FmuInterface(
    "AGVReference",
    "Reference trajectories for AGV tracking: constant curvature (line, arc, circle) or a "
    "warehouse route of lines and arcs with start and stop ramps.",
    (
        _parameter("x_ref0", "Position", 0.0, "Start position x of the reference"),
        _parameter("y_ref0", "Position", 0.0, "Start position y of the reference"),
        _parameter("theta_ref0", "Angle", 0.0, "Start heading of the reference"),
        _parameter("v_ref0", "Velocity", 0.2, "Speed v_r (the cruise speed of a route)"),
        _parameter(
            "omega_ref0",
            "AngularVelocity",
            0.0,
            "Yaw rate omega_r of a constant-curvature reference (unused by a route)",
        ),
        _parameter(
            "route",
            None,
            _ROUTE_DEFAULTS["route"],
            "'line L; arc R DEG; ...', or empty: the route table, else constant curvature",
        ),
        _parameter(
            "ramp_time",
            "Time",
            _ROUTE_DEFAULTS["ramp_time"],
            "Duration of a route's start and stop ramps (>= 0)",
            min=0.0,
        ),
        *_table_parameters(),
        _reference_output("x_ref", "Reference position x in the world frame"),
        _reference_output("y_ref", "Reference position y in the world frame"),
        _reference_output("theta_ref", "Reference heading, counter-clockwise from +x (not wrapped)"),
        _reference_output("v_ref", "Reference forward speed v_r"),
        _reference_output("omega_ref", "Reference yaw rate omega_r"),
        _reference_output("dv_ref", "Time derivative of v_r"),
        _reference_output("domega_ref", "Time derivative of omega_r (within a segment)"),
    ),
)
"""AGVReference: its parameters are :func:`agvfmu.core.make_reference`'s arguments, in order."""

INTERFACES = {i.model_identifier: i for i in (REFERENCE, TRACKER, PLANT)}
"""Model identifier -> interface, in the order the master steps them."""

CONNECTIONS: tuple[tuple[str, str, str, str], ...] = (
    *(("AGVReference", n, "AGVTracker", n) for n in REFERENCE_SIGNALS),
    *(("AGVPlant", n, "AGVTracker", n) for n in POSE_SIGNALS),
    *(("AGVTracker", n, "AGVPlant", n) for n in WHEEL_SIGNALS),
)
"""The closed loop's connections: (from model, output, to model, input)."""


def _check_contract() -> None:
    # the declarations must agree with the core objects they adapt, and with each other
    if TRACKER.outputs != TrackerOutput._fields:
        raise ValueError("AGVTracker's outputs must be TrackerOutput's fields, in order")
    if TRACKER.inputs != REFERENCE_SIGNALS + POSE_SIGNALS or PLANT.inputs != WHEEL_SIGNALS:
        raise ValueError("the tracker's and the plant's inputs must be the joining signals")
    if REFERENCE.outputs != REFERENCE_SIGNALS or PLANT.outputs[:3] != POSE_SIGNALS:
        raise ValueError("the reference's and the plant's outputs must be the joining signals")
    if REFERENCE.parameters != tuple(inspect.signature(make_reference).parameters) + _TABLE:
        raise ValueError("AGVReference's parameters must be make_reference's arguments, then the route table")


_check_contract()
