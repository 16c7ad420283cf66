"""What the three pythonfmu slaves share: the FMI state machine, once, over one interface.

Each slave in ``fmu_src/`` names its :class:`~agvfmu.fmi.interface.FmuInterface` and gives a
getter for each output; :class:`AgvSlave` registers exactly the interface's variables with
pythonfmu (which numbers the value references in that order), stores inputs and parameters
by name, checks the FMI rules (fixed parameters, step size, communication point, finite
inputs) and reports every problem through the FMU's logger and status, never by raising.

This module is carried inside every FMU (with :mod:`agvfmu.core` and
:mod:`agvfmu.fmi.interface`); it needs pythonfmu, which the FMU carries as well, and nothing
else.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pythonfmu import DefaultExperiment, Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from .interface import FIRST_VALUE_REFERENCE, FmuInterface, VariableSpec

__all__ = ["AgvSlave"]

_PYTHONFMU_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_DEFAULTS = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}


class AgvSlave(Fmi2Slave):
    """Base of the agvfmu slaves: the FMI state machine, once; the models stay in the core.

    Subclasses set :attr:`interface` and implement :meth:`output_getter`, :meth:`configure`,
    :meth:`advance` and, if they keep state beyond their variables, :meth:`internal_state` /
    :meth:`restore_internal_state`. ``__init__`` only sets defaults and registers the
    interface's variables: it runs at build time and again on every instantiation and reset.

    No Python exception ever leaves an FMI entry point: pythonfmu turns one into fmi2Fatal,
    after which FMI allows no further call (not even fmi2FreeInstance). Instead:

    * an invalid parameter is logged at exitInitializationMode with status error, and every
      later step is refused the same way;
    * a step size <= 0, or a communication point other than the FMU's time, is logged with
      status error and the step refused;
    * a problem of the inputs (non-finite values) is logged with status discard and
      ``do_step`` returns False (fmi2Discard).

    The FMU's status guard (the FMU's binary, see :mod:`agvfmu.fmi.build`) returns fmi2Error
    for a call during which an error was logged.
    """

    interface: FmuInterface
    """The FMU's variables; also its model name, description and default experiment."""
    author = "agvfmu developers"
    license = "MIT"
    discard_advances_time = False
    """Whether a step refused for bad inputs still moves the FMU's time on (stateless FMUs)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        interface = cls.__dict__.get("interface")
        if interface is not None:  # what pythonfmu reads off the class, from the interface
            cls.description = interface.description
            experiment = interface.default_experiment
            cls.default_experiment = DefaultExperiment(
                start_time=experiment.start_time,
                stop_time=experiment.stop_time,
                step_size=experiment.step_size,
            )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._values: dict[str, Any] = {}
        self._time = 0.0
        self._invalid: str | None = None
        self._initialized = False
        self._parameters = frozenset(self.interface.parameters)
        self._readers: dict[int, Callable[[], Any]] = {}
        self._writable: dict[int, str] = {}
        for spec in self.interface.variables:
            self._register(spec)

    # -- registration (every get and set then goes through the bulk accessors below) ------

    def _register(self, spec: VariableSpec) -> None:
        name = spec.name
        vr = len(self.vars) + FIRST_VALUE_REFERENCE  # the interface's numbering, not pythonfmu's
        if spec.causality == "output":
            getter = self.output_getter(name)
        else:
            self._values[name] = spec.start
            getter = lambda: self._values[name]  # noqa: E731
            self._writable[vr] = name
        self._readers[vr] = getter
        variable = _PYTHONFMU_TYPES[spec.type](
            name,
            causality=Fmi2Causality[spec.causality],
            variability=Fmi2Variability[spec.variability],
            initial=Fmi2Initial[spec.initial] if spec.initial else None,
            description=spec.description,
            getter=self._guarded_getter(name, getter, _DEFAULTS[spec.type]),
        )
        # what pythonfmu's register_variable does, but numbered from FIRST_VALUE_REFERENCE (it
        # counts from 0); the getter is given, and every set goes through the bulk setters below
        variable.value_reference = vr
        self.vars[vr] = variable

    def output_getter(self, name: str) -> Callable[[], Any]:
        """A function returning the current value of output ``name``."""
        raise NotImplementedError(name)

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
        """Hook: inputs or parameters were set (subclasses drop what they cached)."""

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
