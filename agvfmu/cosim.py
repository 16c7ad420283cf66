"""Co-simulation master over fmpy's FMU2Slave: AGVReference -> AGVTracker -> AGVPlant.

Per communication point t_k = t0 + k h (time is counted, never accumulated):

1. read the reference at t_k and the measured pose at t_k (outputs of AGVReference and
   AGVPlant, which have no direct feedthrough);
2. set them as AGVTracker's inputs and read its outputs at t_k (direct feedthrough: they are
   the command for t_k, so there is no extra step of delay and no zero-valued first step);
3. set the wheel speeds as AGVPlant's inputs and step all three over [t_k, t_k + h].

Parameters are applied by name from the model descriptions (an unknown name is an error);
every FMI call that fails raises :class:`~agvfmu.errors.CoSimulationError` carrying the FMU's
own log messages; instances are terminated and freed on every path.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from collections.abc import Mapping
from contextlib import ExitStack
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

from .errors import CoSimulationError, UnknownVariableError
from .paths import default_build_dir
from .scenarios import Scenario
from .simulation import SimulationResult, step_count

__all__ = ["FMUInstance", "cosimulate", "FMU_NAMES"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

FMU_NAMES = ("AGVReference", "AGVTracker", "AGVPlant")
_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
_FATAL = 4
# variable type (FMI 2.0 and 3.0) -> fmpy setter, conversion
_SETTERS: dict[str, tuple[str, Any]] = {
    "Real": ("setReal", float),
    "Float64": ("setReal", float),
    "Integer": ("setInteger", int),
    "Int32": ("setInt32", int),
    "Boolean": ("setBoolean", bool),
    "String": ("setString", str),
}

REFERENCE_OUTPUTS = ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
POSE_OUTPUTS = ("x", "y", "theta")
TRACKER_OUTPUTS = (
    "x_e", "y_e", "theta_e", "v_cmd", "omega_cmd", "omega_left", "omega_right",
)  # fmt: skip


class _FMI3Slave(FMU3Slave):  # type: ignore[misc]
    """An FMI 3.0 co-simulation FMU behind the FMI 2.0 names the master uses.

    getReal/setReal are Float64, the logger is the FMI 2.0 one (adapted), doStep returns
    nothing, and setupExperiment's start time goes to fmi3EnterInitializationMode.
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

    def enterInitializationMode(self) -> None:  # noqa: N802 - fmpy's names
        super().enterInitializationMode(startTime=getattr(self, "_start_time", 0.0))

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
        self.model_description = read_model_description(str(self.path))
        if self.model_description.coSimulation is None:
            raise CoSimulationError(f"{self.path} is not a co-simulation FMU")
        self.name = instance_name or self.model_description.modelName
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.messages: list[str] = []
        self._unzip = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="agvfmu_fmu_"))
        self._initialized = False
        self._instantiated = False
        self._fatal = False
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
            log.log(logging.WARNING if status >= 1 else logging.DEBUG, "%s", text)

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    # -- the one choke point for FMI calls made outside the stepping loop ---------------

    def call(self, function: str, *args: Any) -> Any:
        try:
            return getattr(self.fmu, function)(*args)
        except FMICallException as error:
            raise self.failed(function, error) from None

    def failed(self, what: str, error: FMICallException) -> CoSimulationError:
        """The error to raise for a failed FMI call; remembers an fmi2Fatal."""
        self._fatal = self._fatal or error.status == _FATAL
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
            if self._initialized:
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


def _fmu_paths(fmu_dir: Path | None, fmus: Mapping[str, Path] | None) -> dict[str, Path]:
    folder = Path(fmu_dir) if fmu_dir is not None else default_build_dir()
    paths = {name: folder / f"{name}.fmu" for name in FMU_NAMES}
    paths.update({k: Path(v) for k, v in (fmus or {}).items()})
    return paths


class ClosedLoop:
    """The three FMU instances of a scenario, initialized and joined, on the grid t0 + k h.

    A context manager. :meth:`run` advances between grid indices and returns the rows;
    :meth:`get_state` / :meth:`set_state` save and restore the whole loop through FMI's
    fmi2GetFMUstate / fmi2SetFMUstate (and :meth:`serialize_state` / :meth:`deserialize_state`
    through bytes), which is what a what-if or a tool's step rejection does.
    """

    def __init__(
        self,
        scenario: Scenario,
        fmu_dir: Path | str | None = None,
        step: float | None = None,
        fmus: Mapping[str, Path] | None = None,
        t0: float = 0.0,
    ) -> None:
        self.scenario = scenario
        self.h = scenario.step if step is None else step
        self.t0 = t0
        self.k = 0
        self._paths = _fmu_paths(fmu_dir, fmus)
        self._stack = ExitStack()

    def __enter__(self) -> ClosedLoop:
        try:
            parameters = self.scenario.fmu_parameters()
            self.instances = tuple(
                self._stack.enter_context(FMUInstance(self._paths[name])) for name in FMU_NAMES
            )
            for role, instance in zip(FMU_NAMES, self.instances, strict=True):
                instance.setup(parameters[role], self.t0)
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def run(self, k_stop: int) -> tuple[list[tuple[float, ...]], list[bool]]:
        """Rows for grid points k .. k_stop (both included), stepping up to t_{k_stop}."""
        rows, saturated = _run(*self.instances, self.t0, self.h, self.k, k_stop)
        self.k = k_stop
        return rows, saturated

    def get_state(self) -> tuple[Any, ...]:
        return tuple(i.call("getFMUstate") for i in self.instances) + (self.k,)

    def set_state(self, state: tuple[Any, ...]) -> None:
        for instance, fmu_state in zip(self.instances, state[:-1], strict=True):
            instance.call("setFMUstate", fmu_state)
        self.k = state[-1]

    def serialize_state(self, state: tuple[Any, ...]) -> tuple[Any, ...]:
        return tuple(
            i.call("serializeFMUstate", s) for i, s in zip(self.instances, state[:-1], strict=True)
        ) + (state[-1],)

    def deserialize_state(self, data: tuple[Any, ...]) -> tuple[Any, ...]:
        return tuple(
            i.call("deSerializeFMUstate", d) for i, d in zip(self.instances, data[:-1], strict=True)
        ) + (data[-1],)


def cosimulate(
    scenario: Scenario,
    fmu_dir: Path | str | None = None,
    step: float | None = None,
    stop_time: float | None = None,
    fmus: Mapping[str, Path] | None = None,
) -> SimulationResult:
    """Co-simulate a scenario through the three FMUs.

    Parameters
    ----------
    scenario : Scenario
        Its parameters are applied to the FMUs by name.
    fmu_dir : Path, optional
        Folder with AGVReference.fmu, AGVTracker.fmu and AGVPlant.fmu (default ``build/``).
    step, stop_time : float, optional
        Communication step and stop time, s (default: the scenario's).
    fmus : mapping, optional
        Paths of individual FMUs by model identifier, overriding ``fmu_dir``.
    """
    h = scenario.step if step is None else step
    n = step_count(scenario.stop_time if stop_time is None else stop_time, h)
    with ClosedLoop(scenario, fmu_dir, h, fmus) as loop:
        rows, saturated = loop.run(n)
    return SimulationResult.from_rows(scenario.name, rows, saturated)


def _run(
    ref: FMUInstance,
    tracker: FMUInstance,
    plant: FMUInstance,
    t0: float,
    h: float,
    k_start: int,
    k_stop: int,
) -> tuple[list[tuple[float, ...]], list[bool]]:
    ref_out = ref.refs(REFERENCE_OUTPUTS)
    pose_out = plant.refs(POSE_OUTPUTS)
    tracker_in = tracker.refs(REFERENCE_OUTPUTS + POSE_OUTPUTS)
    tracker_out = tracker.refs(TRACKER_OUTPUTS)
    saturated_ref = tracker.refs(("saturated",))
    wheels_in = plant.refs(("omega_left", "omega_right"))
    get_ref, get_pose = ref.fmu.getReal, plant.fmu.getReal
    set_tracker, get_tracker = tracker.fmu.setReal, tracker.fmu.getReal
    get_saturated, set_wheels = tracker.fmu.getBoolean, plant.fmu.setReal
    steppers = (ref.fmu.doStep, tracker.fmu.doStep, plant.fmu.doStep)
    rows: list[tuple[float, ...]] = []
    saturated: list[bool] = []
    current = ref
    k = k_start
    try:
        for k in range(k_start, k_stop + 1):
            t = t0 + k * h
            current = ref
            r = get_ref(ref_out)
            current = plant
            pose = get_pose(pose_out)
            current = tracker
            set_tracker(tracker_in, r + pose)
            x_e, y_e, theta_e, v_cmd, omega_cmd, left, right = get_tracker(tracker_out)
            saturated.append(bool(get_saturated(saturated_ref)[0]))
            rows.append((t, *r[:5], *pose, x_e, y_e, theta_e, v_cmd, omega_cmd, left, right))
            if k == k_stop:
                break
            current = plant
            set_wheels(wheels_in, [left, right])
            for instance, do_step in zip((ref, tracker, plant), steppers, strict=True):
                current = instance
                do_step(t, h)
    except FMICallException as error:
        raise current.failed(f"FMI call at t = {t0 + k * h!r} s", error) from None
    return rows, saturated
