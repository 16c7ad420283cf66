"""Co-simulation master over fmpy's FMU2Slave: AGVReference -> AGVTracker -> AGVPlant.

Per communication point t_k = t0 + k h (time is counted, never accumulated):

1. read the reference at t_k and the measured pose at t_k (outputs of AGVReference and
   AGVPlant, which have no direct feedthrough);
2. set them as AGVTracker's inputs and read its outputs at t_k (direct feedthrough: they are
   the command for t_k, so there is no extra step of delay and no zero-valued first step);
3. set the wheel speeds as AGVPlant's inputs and step all three over [t_k, t_k + h].

With the tracker's delay prediction (``predict``, see :mod:`agvfmu.sim.rover`), the master
puts a :class:`~agvfmu.sim.rover.TrackerPrediction` between the plant and the tracker: the
tracker's pose inputs are the pose predicted at t_k + lead from the plant's measured pose and
the tracker's own applied wheel speeds, AGVPlant is given the wheel speeds the prediction sends
for them (mapped through the response's delivery with the reference's speed, then channel-
aligned: :meth:`~agvfmu.sim.rover.TrackerPrediction.applied`), and AGVReference runs ``lead``
seconds ahead (it is set up at t0 + lead and stepped on t_k + lead), so the tracker sees the
reference at the predicted instant, as in the in-process loop.

A scenario with a vehicle response (a vehicle file, ``[response]``) runs through the FMUs only
when AGVPlant runs that response exactly: one dead time and one lag on both channels, no
acceleration limit, full delivery, turning in place, no pose delay. AGVPlant is then given the
response's own wheel options (:meth:`~agvfmu.core.response.Response.plant_options`) and the
loop is the in-process loop's (tested to 1e-12), which the result's ``notes`` say once. Any
other response is refused before an FMU is loaded, with what AGVPlant cannot hold
(:func:`wheel_model_gaps`): the in-process loop runs it. A loop over AGVPlant's nearest wheel
model of such a response (while the tracker predicts and maps for the response itself) is a
different loop from the in-process one, and can diverge where the in-process one settles; it
runs only when asked for by name (``nearest_wheel_model=True``, for testing the master's
command path), and says so in its ``notes``.

Parameters are applied by name from the model descriptions (an unknown name is an error);
every FMI call that fails raises :class:`~agvfmu.errors.CoSimulationError` carrying the FMU's
own log messages; instances are terminated and freed on every path.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
from collections.abc import Callable, Mapping
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from ..core import ReferenceSample, Response
from ..errors import ScenarioError
from ..fmi.instance import FMICallException, FMUInstance
from ..fmi.interface import INTERFACES, POSE_SIGNALS, REFERENCE_SIGNALS, TRACKER, WHEEL_SIGNALS
from ..paths import default_build_dir
from .rover import TrackerPrediction
from .scenarios import Scenario
from .simulation import Recorder, SimulationResult, step_count

__all__ = ["ClosedLoop", "cosimulate", "FMU_NAMES", "plant_parameters", "wheel_model_gaps"]

FMU_NAMES = tuple(INTERFACES)
"""The loop's FMUs by model identifier, in the order they are stepped."""
_ERRORS = ("x_e", "y_e", "theta_e")
_COMMANDS = ("v_cmd", "omega_cmd")
_TRACKER_OUT = _ERRORS + _COMMANDS + WHEEL_SIGNALS  # the order of a result row
_PLANT_VELOCITY = ("v", "omega")  # the plant's actual body velocity, read after the pose


def wheel_model_gaps(response: Response) -> list[str]:
    """What of a vehicle response AGVPlant's wheel model cannot hold, in words (empty: it holds it all).

    AGVPlant has one dead time and one first-order lag for both wheels (and so for speed and
    yaw rate alike), a per-wheel acceleration limit (not a forward or a yaw one) and no
    delivery gains, car-like steering or pose delay.
    """
    r = response
    gaps = []
    if r.speed_dead_time != r.yaw_dead_time:
        gaps.append(f"two dead times (speed {r.speed_dead_time:g} s, yaw {r.yaw_dead_time:g} s)")
    if r.speed_lag != r.yaw_lag:
        gaps.append(f"two lags (speed {r.speed_lag:g} s, yaw {r.yaw_lag:g} s)")
    if r.accel_max > 0.0 or r.yaw_accel_max > 0.0:
        shown = [f"{v:g} {u}" for v, u in ((r.accel_max, "m/s²"), (r.yaw_accel_max, "rad/s²")) if v > 0.0]
        gaps.append(f"an acceleration limit ({', '.join(shown)}; AGVPlant's limits each wheel)")
    if r.speed_gain != 1.0 or r.yaw_gain != 1.0:
        gaps.append(f"partial delivery (speed gain {r.speed_gain:g}, yaw gain {r.yaw_gain:g})")
    if r.car_like:
        gaps.append("car-like steering (it cannot turn in place)")
    if r.pose_delay > 0.0:
        gaps.append(f"a pose delay ({r.pose_delay:g} s)")
    return gaps


def plant_parameters(scenario: Scenario, nearest_wheel_model: bool = False) -> tuple[dict[str, Any], str]:
    """AGVPlant's parameters for a scenario, and the note to give when they stand for a response ("").

    Parameters
    ----------
    scenario : Scenario
    nearest_wheel_model : bool
        For a response AGVPlant cannot hold: run its nearest wheel options (the vehicle
        file's ``[plant]``, else :meth:`~agvfmu.core.response.Response.plant_options`) instead of
        refusing; the note says what is left out.

    Raises
    ------
    ScenarioError
        The scenario's vehicle response is one AGVPlant cannot run exactly (what it lacks is
        named, and the in-process loop, which runs the response itself, is pointed to).
    """
    plant = dict(scenario.plant)
    response = scenario.response
    if response is None:
        return plant, ""
    gaps = wheel_model_gaps(response)
    source = f" ({scenario.vehicle_file})" if scenario.vehicle_file else ""
    radius = float(plant["wheel_radius"])
    if gaps and nearest_wheel_model:
        if not scenario.vehicle_file:  # a [response] section: its nearest wheel options
            options = response.plant_options(radius)
            plant.update({k: getattr(options, k) for k in ("dead_time", "wheel_lag", "wheel_accel_max")})
        shown = ", ".join(f"{k} = {plant[k]:g}" for k in ("dead_time", "wheel_lag", "wheel_accel_max"))
        return plant, (
            f"AGVPlant runs the nearest wheel model of {scenario.name}'s vehicle response{source} "
            f"({shown}), without {'; '.join(gaps)}: not the loop the in-process simulation runs"
        )
    if gaps:
        raise ScenarioError(
            f"the FMU loop cannot run {scenario.name}'s vehicle response{source}: it has "
            f"{'; '.join(gaps)}, which AGVPlant (one dead time and one lag for both wheels) cannot "
            "hold; run it in-process (simulate --in-process), which runs the response itself"
        )
    options = response.plant_options(radius)
    plant.update(
        dead_time=options.dead_time, wheel_lag=options.wheel_lag, wheel_accel_max=0.0,
        internal_step=response.internal_step,
    )  # fmt: skip
    note = (
        f"AGVPlant runs {scenario.name}'s vehicle response{source} as its wheel options "
        f"(dead_time = {options.dead_time:g} s, wheel_lag = {options.wheel_lag:g} s), which is "
        "that response exactly"
    )
    return plant, note


def _fmu_paths(fmu_dir: Path | str | None, fmus: Mapping[str, Path] | None) -> dict[str, Path]:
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
        predict: bool | None = None,
        nearest_wheel_model: bool = False,
    ) -> None:
        self.scenario = scenario
        self.nearest_wheel_model = nearest_wheel_model
        self.h = scenario.step if step is None else step
        self.t0 = t0
        self.k = 0
        self._paths = _fmu_paths(fmu_dir, fmus)
        self._stack = ExitStack()
        on = scenario.predict if predict is None else predict
        self.prediction: TrackerPrediction | None = scenario.make_prediction() if on else None
        self.lead = 0.0 if self.prediction is None else self.prediction.lead
        self.notes: tuple[str, ...] = ()

    def __enter__(self) -> ClosedLoop:
        try:
            parameters = self.scenario.fmu_parameters()
            parameters["AGVPlant"], note = plant_parameters(self.scenario, self.nearest_wheel_model)
            self.notes = (note,) if note else ()
            self.instances = tuple(
                self._stack.enter_context(FMUInstance(self._paths[name])) for name in FMU_NAMES
            )
            for role, instance in zip(FMU_NAMES, self.instances, strict=True):
                start = self.t0 + self.lead if role == "AGVReference" else self.t0
                instance.setup(parameters[role], start)
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def run(self, k_stop: int) -> tuple[list[tuple[float, ...]], list[bool]]:
        """Rows for grid points k .. k_stop (both included), stepping up to t_{k_stop}."""
        rows: list[tuple[float, ...]] = []
        saturated: list[bool] = []

        def keep(row: tuple[float, ...], flag: bool) -> bool:
            rows.append(row)
            saturated.append(flag)
            return True

        ref, tracker, plant = self.instances
        self.k = _run(ref, tracker, plant, self.t0, self.h, self.k, k_stop, keep, self.prediction)
        return rows, saturated

    def record(self, k_stop: int, recorder: Recorder) -> None:
        """Hand the rows of grid points k .. k_stop to ``recorder``; stop early where it says."""
        ref, tracker, plant = self.instances
        self.k = _run(ref, tracker, plant, self.t0, self.h, self.k, k_stop, recorder.add, self.prediction)

    # A state is the three FMU states, then (with prediction) a copy of the predictor, then k.

    def get_state(self) -> tuple[Any, ...]:
        fmu_states = tuple(i.call("getFMUstate") for i in self.instances)
        extra = () if self.prediction is None else (copy.deepcopy(self.prediction),)
        return fmu_states + extra + (self.k,)

    def set_state(self, state: tuple[Any, ...]) -> None:
        count = len(self.instances)
        for instance, fmu_state in zip(self.instances, state[:count], strict=True):
            instance.call("setFMUstate", fmu_state)
        if self.prediction is not None:
            self.prediction = copy.deepcopy(state[count])
        self.k = state[-1]

    def serialize_state(self, state: tuple[Any, ...]) -> tuple[Any, ...]:
        count = len(self.instances)
        fmu_data = tuple(
            i.call("serializeFMUstate", s) for i, s in zip(self.instances, state[:count], strict=True)
        )
        return fmu_data + tuple(pickle.dumps(p) for p in state[count:-1]) + (state[-1],)

    def deserialize_state(self, data: tuple[Any, ...]) -> tuple[Any, ...]:
        count = len(self.instances)
        fmu_states = tuple(
            i.call("deSerializeFMUstate", d) for i, d in zip(self.instances, data[:count], strict=True)
        )
        return fmu_states + tuple(pickle.loads(p) for p in data[count:-1]) + (data[-1],)


def cosimulate(
    scenario: Scenario,
    fmu_dir: Path | str | None = None,
    step: float | None = None,
    stop_time: float | None = None,
    fmus: Mapping[str, Path] | None = None,
    recorder: Callable[[int], Recorder] | None = None,
    predict: bool | None = None,
    nearest_wheel_model: bool = False,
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
    recorder : callable, optional
        Makes the :class:`~agvfmu.sim.simulation.Recorder` for a run of that many rows; by
        default every row is kept in memory. A diverging run stops at its first bad row.
    predict : bool, optional
        The tracker's delay prediction on or off (default: the scenario's ``predict``).
    nearest_wheel_model : bool
        Run a vehicle response AGVPlant cannot hold on its nearest wheel model instead of
        refusing it (see :func:`plant_parameters`; not the in-process loop).

    Raises
    ------
    ScenarioError
        Before any FMU is loaded or any row recorded, for a vehicle response AGVPlant cannot
        run exactly (:func:`wheel_model_gaps`).
    """
    h = scenario.step if step is None else step
    n = step_count(scenario.stop_time if stop_time is None else stop_time, h)
    plant_parameters(scenario, nearest_wheel_model)  # refused before anything is started
    record = (recorder or (lambda total: Recorder(scenario.name, total)))(n + 1)
    try:
        with ClosedLoop(scenario, fmu_dir, h, fmus, predict=predict,
                        nearest_wheel_model=nearest_wheel_model) as loop:  # fmt: skip
            loop.record(n, record)
    except BaseException:
        record.abort()
        raise
    result = record.result()
    return dataclasses.replace(result, notes=loop.notes) if loop.notes else result


def _run(
    ref: FMUInstance,
    tracker: FMUInstance,
    plant: FMUInstance,
    t0: float,
    h: float,
    k_start: int,
    k_stop: int,
    emit: Callable[[tuple[float, ...], bool], bool],
    prediction: TrackerPrediction | None = None,
) -> int:
    """Run grid points k_start .. k_stop, handing each row to ``emit``; the grid index reached.

    ``emit`` returning False stops the run after that row, without stepping past it. With a
    ``prediction`` the tracker is given the predicted pose, and the reference FMU is stepped
    ``prediction.lead`` ahead (it was set up there).
    """
    lead = 0.0 if prediction is None else prediction.lead
    ref_out = ref.refs(REFERENCE_SIGNALS)
    pose_out = plant.refs(POSE_SIGNALS + _PLANT_VELOCITY)
    tracker_in = tracker.refs(TRACKER.inputs)
    tracker_out = tracker.refs(_TRACKER_OUT)
    saturated_ref = tracker.refs(("saturated",))
    wheels_in = plant.refs(WHEEL_SIGNALS)
    get_ref, get_pose = ref.fmu.getReal, plant.fmu.getReal
    set_tracker, get_tracker = tracker.fmu.setReal, tracker.fmu.getReal
    get_saturated, set_wheels = tracker.fmu.getBoolean, plant.fmu.setReal
    steppers = (ref.fmu.doStep, tracker.fmu.doStep, plant.fmu.doStep)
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
            x, y, theta, v, omega = pose
            seen = pose[:3] if prediction is None else list(prediction.predict((x, y, theta), t))
            set_tracker(tracker_in, r + seen)
            x_e, y_e, theta_e, v_cmd, omega_cmd, left, right = get_tracker(tracker_out)
            flag = bool(get_saturated(saturated_ref)[0])
            row = (
                t,
                *r[:5],
                x,
                y,
                theta,
                x_e,
                y_e,
                theta_e,
                v_cmd,
                omega_cmd,
                left,
                right,
                float(flag),
                v,
                omega,
            )
            if not emit(row, flag) or k == k_stop:
                break
            if prediction is not None:
                left, right = prediction.applied(t, left, right, ReferenceSample(*r))
            current = plant
            set_wheels(wheels_in, [left, right])
            for instance, do_step in zip((ref, tracker, plant), steppers, strict=True):
                current = instance
                do_step(t + lead if instance is ref else t, h)
    except FMICallException as error:
        raise current.failed(f"FMI call at t = {t0 + k * h!r} s", error) from None
    return k
