"""One FMU instance through fmpy: the single choke point of every FMI call agvfmu makes.

:class:`FMUInstance` loads an FMI 2.0 or 3.0 co-simulation FMU, resolves value references by
name from its model description, routes every call made outside a hot loop through
:meth:`FMUInstance.call` (a failed call becomes one :class:`~agvfmu.errors.CoSimulationError`
carrying the FMU's own log lines, and an fmi2Fatal is remembered so that no further call is
made), and terminates and frees the instance on every path.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

from ..errors import CoSimulationError, UnknownVariableError

__all__ = ["FMUInstance", "FMICallException", "FATAL"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
ERROR = 3
FATAL = 4
"""fmi2Fatal (and fmi3Fatal): after it, FMI allows no call to the instance."""
# variable type (FMI 2.0 and 3.0) -> fmpy setter, conversion
_SETTERS: dict[str, tuple[str, Any]] = {
    "Real": ("setReal", float),
    "Float64": ("setReal", float),
    "Integer": ("setInteger", int),
    "Int32": ("setInt32", int),
    "Boolean": ("setBoolean", bool),
    "String": ("setString", str),
}


class _FMI3Slave(FMU3Slave):  # type: ignore[misc]
    """An FMI 3.0 co-simulation FMU behind the FMI 2.0 names the master uses.

    getReal/setReal are Float64, the logger is the FMI 2.0 one (adapted), doStep returns
    nothing, and setupExperiment's start and stop time go to fmi3EnterInitializationMode.
    """

    def instantiate(self, visible: bool = False, callbacks: Any = None, loggingOn: bool = False) -> None:
        logger = callbacks.logger if callbacks is not None else None
        name = self.instanceName.encode()

        def log_message(_env: Any, status: int, category: bytes, message: bytes) -> None:
            if logger is not None:
                logger(None, name, status, category, message)

        super().instantiate(visible=visible, loggingOn=loggingOn, logMessage=log_message)

    def setupExperiment(
        self, tolerance: float | None = None, startTime: float = 0.0, stopTime: Any = None
    ) -> None:
        self._start_time = startTime
        self._stop_time = stopTime

    def enterInitializationMode(self) -> None:  # noqa: N802 - fmpy's names
        super().enterInitializationMode(
            startTime=getattr(self, "_start_time", 0.0), stopTime=getattr(self, "_stop_time", None)
        )

    def getReal(self, vr: list[int]) -> list[float]:  # noqa: N802
        return list(self.getFloat64(vr))

    def setReal(self, vr: list[int], value: list[float]) -> None:  # noqa: N802
        self.setFloat64(vr, value)

    def doStep(self, t: float, h: float, noSetFMUStatePriorToCurrentPoint: bool = True) -> None:  # noqa: N802
        super().doStep(t, h, noSetFMUStatePriorToCurrentPoint)

    def getFMUstate(self) -> Any:  # noqa: N802
        return self.getFMUState()

    def setFMUstate(self, state: Any) -> None:  # noqa: N802
        self.setFMUState(state)

    def serializeFMUstate(self, state: Any) -> bytes:  # noqa: N802
        return bytes(self.serializeFMUState(state))

    def deSerializeFMUstate(self, data: bytes) -> Any:  # noqa: N802
        return self.deserializeFMUState(data)


class FMUInstance:
    """One co-simulation FMU instance, loaded through fmpy, with names resolved once.

    FMI 2.0 and FMI 3.0 FMUs both work (an FMI 3.0 one behind the same calls).

    Use as a context manager: the instance is terminated (if initialized) and freed, and its
    extracted folder removed, however the block ends.
    """

    def __init__(self, path: Path, instance_name: str | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise CoSimulationError(f"FMU {self.path} not found (run 'agvfmu build' first)")
        try:
            self.model_description = read_model_description(str(self.path))
        except (zipfile.BadZipFile, OSError, KeyError) as error:  # not a zip, or no modelDescription.xml
            raise CoSimulationError(f"{self.path}: not an FMU ({error})") from None
        except Exception as error:  # fmpy raises bare Exceptions for an invalid model description
            raise CoSimulationError(f"{self.path}: not a valid FMU: {error}") from None
        if self.model_description.coSimulation is None:
            raise CoSimulationError(f"{self.path} is not a co-simulation FMU")
        self.name = instance_name or self.model_description.modelName
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.messages: list[str] = []
        self._unzip = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="agvfmu_fmu_"))
        self._initialized = False
        self._instantiated = False
        self._fatal = False
        self._in_error = False  # an Error was logged: FMI's error state, where Terminate is not allowed
        self._callbacks = self._make_callbacks()
        kind = _FMI3Slave if self.model_description.fmiVersion.startswith("3") else FMU2Slave
        try:
            self.fmu = kind(
                guid=self.model_description.guid,
                unzipDirectory=self._unzip,
                modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                instanceName=self.name,
            )
        except Exception as error:  # fmpy raises a bare Exception when the library fails to load
            shutil.rmtree(self._unzip, ignore_errors=True)
            raise CoSimulationError(f"{self.path}: cannot load the FMU's binary: {error}") from None

    def _make_callbacks(self) -> fmi2CallbackFunctions:
        def logger(_env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            text = f"{instance.decode(errors='replace')} [{label}] {message.decode(errors='replace')}"
            self.messages.append(text)
            self._in_error = self._in_error or status == ERROR
            log.log(logging.WARNING if status >= 1 else logging.DEBUG, "%s", text)

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    # -- the one choke point for FMI calls made outside the stepping loop ---------------

    def call(self, function: str, *args: Any) -> Any:
        """Call fmpy's ``function`` on the instance; a failure raises CoSimulationError.

        Raises
        ------
        CoSimulationError
            The call failed (its status and the FMU's log lines are in the error), or the
            FMU returned fmi2Fatal earlier: then the call is not made at all.
        """
        if self._fatal:
            raise self.error(
                f"{function} not called: the FMU returned fmi2Fatal earlier, after which FMI allows no call"
            )
        try:
            result = getattr(self.fmu, function)(*args)
        except FMICallException as error:
            raise self.failed(function, error) from None
        if function == "reset":
            self._in_error = False  # back to the instantiated state
        return result

    def failed(self, what: str, error: FMICallException) -> CoSimulationError:
        """The error to raise for a failed FMI call; remembers an fmi2Fatal."""
        self._fatal = self._fatal or error.status == FATAL
        return self.error(f"{what} failed ({_STATUS[error.status]})")

    def error(self, what: str) -> CoSimulationError:
        return CoSimulationError(f"{self.name}: {what}", self.messages)

    # -- lifecycle -------------------------------------------------------------------------

    def __enter__(self) -> FMUInstance:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def setup(self, parameters: Mapping[str, Any], start_time: float = 0.0) -> None:
        """Instantiate, set the parameters by name and run the initialization."""
        unknown = sorted(set(parameters) - set(self.variables))
        if unknown:
            raise UnknownVariableError(f"{self.name} has no variable {', '.join(map(repr, unknown))}")
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as error:  # fmpy raises a bare Exception when instantiation fails
            raise self.error(f"instantiation failed: {error}") from None
        self._instantiated = True
        self.call("setupExperiment", None, start_time)
        self.call("enterInitializationMode")
        for name, value in parameters.items():
            self.set_value(name, value)
        self.call("exitInitializationMode")
        self._initialized = True

    def set_value(self, name: str, value: Any) -> None:
        variable = self.variables[name]
        if variable.causality not in ("parameter", "input"):
            raise UnknownVariableError(f"{self.name}.{name} is not a parameter or an input")
        setter, convert = _SETTERS[variable.type]
        if convert is int and value != int(value):
            raise ValueError(f"{self.name}.{name} is an integer, got {value!r}")
        self.call(setter, [variable.valueReference], [convert(value)])

    def refs(self, names: tuple[str, ...]) -> list[int]:
        """Value references of variables, looked up by name."""
        try:
            return [self.variables[n].valueReference for n in names]
        except KeyError as missing:
            raise UnknownVariableError(f"{self.name} has no variable {missing}") from None

    def close(self) -> None:
        """Terminate and free the instance; after fmi2Fatal, make no further call at all.

        FMI 2.0 allows no call to an FMU after it returned fmi2Fatal (pythonfmu's slaves
        return it when their Python code raises, and freeing them then corrupts the heap),
        so such an instance and its library are left as they are.
        """
        try:
            if self._fatal:
                log.warning("%s: not freed after fmi2Fatal, as FMI 2.0 requires", self.name)
                return
            if self._initialized and not self._in_error:  # FMI allows only free in the error state
                try:
                    self.fmu.terminate()
                except FMICallException:
                    log.warning("%s: fmi2Terminate failed", self.name)
            if self._instantiated:
                self.fmu.freeInstance()
            else:
                self.fmu.freeLibrary()
        finally:
            self._initialized = self._instantiated = False
            shutil.rmtree(self._unzip, ignore_errors=True)
