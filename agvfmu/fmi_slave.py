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

__all__ = ["UNITS", "DECLARED_TYPES", "VariableSpec", "AgvSlave", "geometry_parameters"]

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


def geometry_parameters() -> tuple[VariableSpec, VariableSpec]:
    """wheel_radius and track_width, declared alike by the tracker and the plant."""
    from .core.params import Vehicle

    default = Vehicle()
    return (
        VariableSpec("wheel_radius", "Real", "parameter", "Wheel radius r (> 0)", "Length",
                     default.wheel_radius, min=1e-9),
        VariableSpec("track_width", "Real", "parameter",
                     "Track width b, distance between the wheels (> 0)", "Length",
                     default.track_width, min=1e-9),
    )  # fmt: skip


_DEFAULTS = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}


class AgvSlave(Fmi2Slave):
    """Base of the agvfmu slaves: the FMI state machine, once; the models stay in the core.

    Subclasses declare their variables in ``__init__`` (which only sets defaults and declares:
    it runs at build time and again on every instantiation and reset) and implement
    :meth:`configure`, :meth:`advance` and, if they keep state beyond their variables,
    :meth:`internal_state` / :meth:`restore_internal_state`.

    No Python exception ever leaves an FMI entry point: pythonfmu turns one into fmi2Fatal,
    after which FMI allows no further call (not even fmi2FreeInstance). Instead:

    * an invalid parameter is logged at exitInitializationMode with status error, and every
      later step is refused the same way;
    * a step size <= 0, or a communication point other than the FMU's time, is logged with
      status error and the step refused;
    * a problem of the inputs (non-finite values) is logged with status discard and
      ``do_step`` returns False (fmi2Discard).

    The FMU's status guard (the FMU's binary, see :mod:`agvfmu.fmu_build`) returns fmi2Error
    for a call during which an error was logged.
    """

    author = "agvfmu"
    license = "MIT"
    discard_advances_time = False
    """Whether a step refused for bad inputs still moves the FMU's time on (stateless FMUs)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.agv_variables: list[VariableSpec] = []
        self._values: dict[str, Any] = {}
        self._time = 0.0
        self._invalid: str | None = None
        self._initialized = False
        self._parameters: set[str] = set()
        self._readers: dict[int, Callable[[], Any]] = {}
        self._writable: dict[int, str] = {}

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
        name = spec.name
        if spec.causality == "parameter":
            self._parameters.add(name)
        if spec.causality != "output":
            self._values[name] = spec.start
            if getter is None:
                getter = lambda: self._values[name]  # noqa: E731
            if setter is None:
                setter = lambda value: self._set_value(name, value)  # noqa: E731
        elif getter is None:
            raise ValueError(f"{name}: an output needs a getter")
        self.agv_variables.append(spec)
        self._readers[len(self.vars)] = getter  # the value reference pythonfmu will give it
        if spec.causality != "output":
            self._writable[len(self.vars)] = name
        variable = _PYTHONFMU_TYPES[spec.type](
            name,
            causality=Fmi2Causality[spec.causality],
            variability=Fmi2Variability[spec.variability],
            initial=Fmi2Initial[spec.initial] if spec.initial else None,
            description=spec.description,
            getter=self._guarded_getter(name, getter, _DEFAULTS[spec.type]),
            setter=setter,
        )
        self.register_variable(variable, nested=False)

    def _guarded_getter(self, name: str, getter: Callable[[], Any], default: Any) -> Callable[[], Any]:
        def guarded() -> Any:
            try:
                return getter()
            except Exception as error:  # the FMI boundary: report, never raise (see class doc)
                self.log_error(f"{self.modelName}: {name} cannot be computed: {error}")
                return default

        return guarded

    # -- bulk access: one guarded call per FMI call, not one per variable ------------------

    def _read(self, vrs: list[int], convert: Callable[[Any], Any], default: Any) -> list[Any]:
        try:
            readers = self._readers
            return [convert(readers[vr]()) for vr in vrs]
        except Exception as error:  # the FMI boundary: report, never raise (see class doc)
            self.log_error(f"{self.modelName}: value references {list(vrs)} cannot be read: {error}")
            return [default] * len(vrs)

    def _write(self, vrs: list[int], values: list[Any]) -> None:
        try:
            names = [self._writable[vr] for vr in vrs]
        except KeyError as missing:
            self.log_error(f"{self.modelName}: value reference {missing} is not an input or parameter")
            return
        if self._initialized and not self._parameters.isdisjoint(names):
            fixed = sorted(self._parameters.intersection(names))
            self.log_error(
                f"{self.modelName}: parameter {', '.join(fixed)} is fixed: set it before "
                "exitInitializationMode"
            )
            return
        self._values.update(zip(names, values, strict=True))
        self.on_values_set(names)

    def get_real(self, vrs: list[int]) -> list[float]:
        return self._read(vrs, float, 0.0)

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._read(vrs, int, 0)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._read(vrs, bool, False)

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._read(vrs, str, "")

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._write(vrs, values)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._write(vrs, values)

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._write(vrs, values)

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._write(vrs, values)

    def on_values_set(self, names: list[str]) -> None:
        for name in names:
            self.on_value_set(name)

    def _set_value(self, name: str, value: Any) -> None:
        if self._initialized and name in self._parameters:
            self.log_error(
                f"{self.modelName}: parameter {name} is fixed: set it before exitInitializationMode"
            )
            return
        self._values[name] = value
        self.on_value_set(name)

    def on_value_set(self, name: str) -> None:
        """Hook: an input or parameter was set (subclasses drop what they cached)."""

    def value(self, name: str) -> Any:
        return self._values[name]

    # -- what subclasses implement ----------------------------------------------------------

    def configure(self) -> None:
        """Build the model from the parameters; raise ValueError naming a bad one."""

    def advance(self, current_time: float, step_size: float) -> str | None:
        """Do one step; return None, or why the inputs do not allow it (a discard)."""
        return None

    def internal_state(self) -> Any:
        """What evolves beyond the variables, as JSON-able data."""
        return None

    def restore_internal_state(self, state: Any) -> None:
        """Restore what :meth:`internal_state` returned (variables are already restored)."""

    # -- FMI entry points -------------------------------------------------------------------

    def setup_experiment(self, start_time: float, stop_time: Any = None, tolerance: Any = None) -> None:
        self._time = float(start_time)

    def exit_initialization_mode(self) -> None:
        self._initialized = True
        try:
            self.configure()
            self._invalid = None
        except Exception as error:  # the FMI boundary: report, never raise (see class doc)
            self._invalid = str(error)
            self.log_error(f"{self.modelName}: invalid parameter: {error}")

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._invalid is not None:
            self.log_error(f"{self.modelName}: no step with an invalid parameter: {self._invalid}")
            return False
        if not (math.isfinite(step_size) and step_size > 0.0):
            self.log_error(f"{self.modelName}: step size {step_size!r} s refused: it must be > 0")
            return False
        tolerance = 1e-10 * max(1.0, abs(self._time))
        if not (math.isfinite(current_time) and abs(current_time - self._time) <= tolerance):
            self.log_error(
                f"{self.modelName}: communication point t = {current_time!r} s refused: "
                f"the FMU is at t = {self._time!r} s"
            )
            return False
        try:
            problem = self.advance(current_time, step_size)
        except Exception as error:  # the FMI boundary: report, never raise (see class doc)
            self.log_error(f"{self.modelName}: step at t = {current_time!r} s failed: {error}")
            return False
        if problem is None or self.discard_advances_time:
            self._time = current_time + step_size
        if problem is not None:
            self.log(f"{self.modelName}: step at t = {current_time!r} s: {problem}", Fmi2Status.discard)
            return False
        return True

    # -- FMU state: complete, not only the registered variables -----------------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        return {
            "time": self._time,
            "invalid": self._invalid,
            "initialized": self._initialized,
            "values": dict(self._values),
            "internal": self.internal_state(),
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        try:
            self._time = float(state["time"])
            self._invalid = state["invalid"]
            self._initialized = bool(state["initialized"])
            self._values = dict(state["values"])
            self.restore_internal_state(state["internal"])
        except Exception as error:  # the FMI boundary: report, never raise (see class doc)
            self.log_error(f"{self.modelName}: the FMU state could not be restored: {error}")

    # -- reporting ------------------------------------------------------------------------

    def log_error(self, message: str) -> None:
        self.log(message, Fmi2Status.error)

    def first_non_finite(self, names: tuple[str, ...]) -> str | None:
        """'name = value' of the first of these Real variables that is not finite, else None."""
        values = self._values
        if math.isfinite(sum(values[name] for name in names)):  # a NaN or inf anywhere shows here
            return None
        for name in names:
            if not math.isfinite(values[name]):
                return f"{name} = {values[name]!r}"
        return None  # finite values whose sum overflowed
