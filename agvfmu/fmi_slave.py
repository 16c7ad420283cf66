"""What the three pythonfmu slaves share: variables declared once, with units and dependencies.

Each slave in ``fmu_src/`` declares every variable once, through :meth:`AgvSlave.declare`,
with its FMI type, causality, unit (through a declared type), description, start value,
bounds and the variables it depends on. pythonfmu registers it (and numbers its value
reference by the order of declaration); :mod:`agvfmu.fmu_build` writes the units, types,
bounds and ModelStructure that pythonfmu does not, from the same declarations, and renders
each FMU's documentation from them too.

This module is carried inside every FMU (with :mod:`agvfmu.core`); it needs pythonfmu, which
the FMU carries as well, and nothing else.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

__all__ = ["UNITS", "DECLARED_TYPES", "VariableSpec", "AgvSlave"]

# unit name -> SI base-unit exponents (FMI 2.0 BaseUnit attributes)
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

# declared type name -> (quantity, unit)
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

_PYTHONFMU_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


@dataclass(frozen=True)
class VariableSpec:
    """One FMU variable, declared once.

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
        Start value of inputs and parameters.
    min, max : float or None
        Bounds written to the model description (inclusive, as FMI defines them).
    depends_on : tuple of str
        For an output: the inputs it depends on directly (ModelStructure/Outputs).
    initial_depends_on : tuple of str
        For an output: the inputs and parameters its initial value depends on
        (ModelStructure/InitialUnknowns).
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

    @property
    def unit(self) -> str | None:
        return DECLARED_TYPES[self.declared_type][1] if self.declared_type else None

    @property
    def variability(self) -> str:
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


class AgvSlave(Fmi2Slave):
    """Base of the agvfmu slaves: declaration of variables, logging and parameter checks.

    Constructors of subclasses only set defaults and declare variables (they run at build
    time and again on every instantiation and reset).
    """

    author = "agvfmu"
    license = "MIT"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.agv_variables: list[VariableSpec] = []
        self._values: dict[str, Any] = {}

    # -- declaration ----------------------------------------------------------------------

    def declare(
        self,
        spec: VariableSpec,
        getter: Callable[[], Any] | None = None,
        setter: Callable[[Any], None] | None = None,
    ) -> None:
        """Register ``spec`` with pythonfmu; inputs and parameters are stored by name."""
        if spec.type == "Real" and spec.declared_type not in DECLARED_TYPES:
            raise ValueError(f"{spec.name}: a Real needs a declared type with a unit")
        if spec.causality != "output":
            self._values[spec.name] = spec.start
            name = spec.name
            if getter is None:
                getter = lambda: self._values[name]  # noqa: E731
            if setter is None:
                setter = lambda value: self._set_value(name, value)  # noqa: E731
        self.agv_variables.append(spec)
        variable = _PYTHONFMU_TYPES[spec.type](
            spec.name,
            causality=Fmi2Causality[spec.causality],
            variability=Fmi2Variability[spec.variability],
            initial=Fmi2Initial[spec.initial] if spec.initial else None,
            description=spec.description,
            getter=getter,
            setter=setter,
        )
        self.register_variable(variable, nested=False)

    def _set_value(self, name: str, value: Any) -> None:
        self._values[name] = value
        self.on_value_set(name)

    def on_value_set(self, name: str) -> None:
        """Hook: an input or parameter was set (subclasses drop what they cached)."""

    def value(self, name: str) -> Any:
        return self._values[name]

    # -- reporting ------------------------------------------------------------------------

    def log_error(self, message: str) -> None:
        self.log(message, Fmi2Status.error)

    def log_warning(self, message: str) -> None:
        self.log(message, Fmi2Status.warning)

    def finite_values(self, names: tuple[str, ...] | list[str]) -> list[float]:
        """Values of Real variables by name; ValueError naming the first non-finite one."""
        values = []
        for name in names:
            value = float(self._values[name])
            if not math.isfinite(value):
                raise ValueError(f"{name} = {value!r} is not finite")
            values.append(value)
        return values
