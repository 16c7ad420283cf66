"""The closed loop in-process (no FMUs), the result table both simulations share, and metrics.

The loop is the one the co-simulation master runs through the FMUs, in the same order: at
t_k = t0 + k h the reference and the measured pose at t_k give the command, which the plant
holds over [t_k, t_k + h]. The row at t_k records the reference, the measured pose, the errors
and the command of t_k, so both simulations produce the same CSV.

Both loops hand their rows to a :class:`Recorder` as they come: it streams them to the CSV,
keeps the metrics exactly (settling times, peaks, final errors) while keeping at most a bounded
number of rows in memory, reports progress, and stops the run at the first row that is not
finite or whose position error exceeds the divergence bound (judged against the size of the
trajectory, :func:`divergence_bound`): a diverging run is a result (``diverged_at``), not a
silent number.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from ..core import Vehicle, track
from ..core.kinematics import body_velocity, select_scalar, wheel_speeds
from ..core.response import limit_command
from .scenarios import Scenario

__all__ = [
    "COLUMNS",
    "SETTLING_TOLERANCE",
    "DIVERGENCE_BOUND",
    "DIVERGENCE_FACTOR",
    "divergence_bound",
    "divergence_bounds",
    "SimulationResult",
    "Metrics",
    "Recorder",
    "step_count",
    "simulate",
    "read_csv",
]

COLUMNS = (
    "time",
    "x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref",
    "x", "y", "theta",
    "x_e", "y_e", "theta_e",
    "v_cmd", "omega_cmd",
    "omega_left", "omega_right",
    "saturated",
    "v", "omega",
)  # fmt: skip
"""The CSV columns, in order: time, the reference, the measured pose, the errors, the command
the law asked for (``v_cmd``, ``omega_cmd``), the wheel speeds commanded after the limit,
whether the limit acted (1 or 0), and the plant's actual body speed and yaw rate (``v``,
``omega``: what its wheels did at that instant; nan where it is not known, as in a gateway
log)."""

SETTLING_TOLERANCE = {"x_e": 0.02, "y_e": 0.02, "theta_e": 0.02}
"""Band (m, m, rad) the errors must stay in for a run to count as settled."""

DIVERGENCE_BOUND = 100.0
"""A position error hypot(x_e, y_e) beyond this many metres ends a run as diverged whatever the
trajectory (as does any non-finite value); the batch simulator flags its runs by this bound."""

DIVERGENCE_FACTOR = 10.0
"""The per-run loops also end a run as diverged when its position error exceeds this many times
the size of the trajectory so far (:func:`divergence_bound`): 57 m off a 1 m circle is a
diverged run, even though it is within :data:`DIVERGENCE_BOUND`."""

DIVERGENCE_FLOOR = 1.0
"""m: the relative bound is never below this (a trajectory that has hardly started)."""


def divergence_bound(
    extent: float, factor: float = DIVERGENCE_FACTOR, ceiling: float = DIVERGENCE_BOUND
) -> float:
    """The position error (m) beyond which a run counts as diverged, for a trajectory of ``extent``.

    ``extent`` is the diagonal (m) of the box holding the reference's positions so far and
    the AGV's start: the bound is ``factor`` (:data:`DIVERGENCE_FACTOR`) times it, at least
    :data:`DIVERGENCE_FLOOR` and at most ``ceiling`` (:data:`DIVERGENCE_BOUND`).
    """
    return min(ceiling, max(DIVERGENCE_FLOOR, factor * extent))


def divergence_bounds(data: np.ndarray) -> np.ndarray:
    """:func:`divergence_bound` at each row of a run's table (columns :data:`COLUMNS`), m.

    What the :class:`Recorder` applied row by row, for a run read back from its rows (a CSV).
    """
    if len(data) == 0:
        return np.empty(0)
    x_ref, y_ref = data[:, COLUMNS.index("x_ref")], data[:, COLUMNS.index("y_ref")]
    start = data[0, COLUMNS.index("x")], data[0, COLUMNS.index("y")]
    x = np.concatenate([[start[0]], x_ref])
    y = np.concatenate([[start[1]], y_ref])
    known = np.isfinite(x) & np.isfinite(y)
    xs, ys = np.where(known, x, np.nan), np.where(known, y, np.nan)
    with np.errstate(invalid="ignore"):
        width = np.fmax.accumulate(xs) - np.fmin.accumulate(xs)
        height = np.fmax.accumulate(ys) - np.fmin.accumulate(ys)
    extent: npt.NDArray[np.float64] = np.nan_to_num(np.hypot(width, height)[1:], nan=0.0)
    return np.minimum(DIVERGENCE_BOUND, np.maximum(DIVERGENCE_FLOOR, DIVERGENCE_FACTOR * extent))


def step_count(stop_time: float, step: float) -> int:
    """Number of steps of size ``step`` to reach ``stop_time``; it must be a whole number."""
    if not (step > 0.0 and math.isfinite(step)):
        raise ValueError(f"step must be a positive number of seconds, got {step!r}")
    if not (stop_time > 0.0 and math.isfinite(stop_time)):
        raise ValueError(f"stop time must be a positive number of seconds, got {stop_time!r}")
    n = round(stop_time / step)
    if n < 1 or not math.isclose(n * step, stop_time, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"stop time {stop_time!r} s is not a whole number of {step!r} s steps")
    return n


@dataclass(frozen=True)
class Metrics:
    """What the paper's table compares, measured on one run.

    ``peak_v`` and ``peak_omega`` are the law's requests (``v_cmd``, ``omega_cmd``), as the
    batch simulator measures them; what the plant drove is :meth:`SimulationResult.driven`.
    ``peak_wheel`` is the wheel commands after the limit (what the plant was sent).
    """

    settling_x: float
    settling_y: float
    settling_theta: float
    peak_v: float
    peak_omega: float
    peak_wheel: float
    final_x_e: float
    final_y_e: float
    final_theta_e: float

    @property
    def settling(self) -> float:
        """Time after which all three errors stay in their band, s."""
        return max(self.settling_x, self.settling_y, self.settling_theta)


@dataclass(frozen=True)
class SimulationResult:
    """A closed-loop run: one row per communication point, columns :data:`COLUMNS`."""

    scenario: str
    data: np.ndarray
    saturated: np.ndarray
    diverged_at: float | None = None
    """Time of the first non-finite or out-of-bound row, s; None for a run that did not diverge."""
    exact_metrics: Metrics | None = None
    """Metrics over every row, when ``data`` holds only a bounded subset of them."""
    notes: tuple[str, ...] = ()
    """What the run says of itself (e.g. that AGVPlant ran a vehicle response as its wheel options)."""
    exact_driven: tuple[float, float] | None = None
    """:meth:`driven` over every row, when ``data`` holds only a bounded subset of them."""

    def driven(self) -> tuple[float, float]:
        """Peak |v| (m/s) and |omega| (rad/s) the plant drove: its actual ``v``, ``omega`` columns.

        Under a wheel limit these are what the vehicle did, not what the law asked for
        (``Metrics.peak_v``); nan where the run has no plant velocity (a gateway log).
        """
        if self.exact_driven is not None:
            return self.exact_driven
        peaks = []
        for column in ("v", "omega"):
            values = np.abs(self[column]) if len(self.data) else np.empty(0)
            values = values[np.isfinite(values)]
            peaks.append(float(values.max()) if values.size else math.nan)
        return peaks[0], peaks[1]

    def __getitem__(self, column: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(column)]

    def metrics(self) -> Metrics:
        """The run's metrics: the Recorder's, over every row (replayed when they were not kept)."""
        if self.exact_metrics is not None:
            return self.exact_metrics
        replay = Recorder(self.scenario, len(self.data), keep=2, bound=math.inf, relative=math.inf)
        for row, flag in zip(self.data.tolist(), self.saturated.tolist(), strict=True):
            replay.add(tuple(row), flag)
        return replay.metrics()

    def to_csv(self, path: Path) -> Path:
        """Write the run as CSV with a header of :data:`COLUMNS`, 17 significant digits."""
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="", encoding="utf-8") as stream:
            writer = csv.writer(stream)
            writer.writerow(COLUMNS)
            writer.writerows([repr(float(v)) for v in row] for row in self.data)
        return path

    @classmethod
    def from_rows(
        cls, scenario: str, rows: list[tuple[float, ...]], saturated: list[bool]
    ) -> SimulationResult:
        return cls(scenario, np.asarray(rows, dtype=float), np.asarray(saturated, dtype=bool))


class Recorder:
    """Takes a run's rows as they come: CSV, exact metrics, bounded memory, divergence, progress.

    Parameters
    ----------
    scenario : str
        The run's name.
    total : int
        Number of rows the run will have if it does not diverge (n + 1).
    csv_path : Path, optional
        Stream the rows there (written to ``NAME.part`` and renamed by :meth:`result`, removed by
        :meth:`abort`, so a failed run leaves no half-written file).
    keep : int, optional
        Largest number of rows kept in memory (evenly spaced, first and last kept); all when None.
    bound : float
        Divergence bound on the position error hypot(x_e, y_e), m, whatever the trajectory.
    relative : float
        The run also diverges where the position error exceeds ``relative`` times the
        trajectory's size so far (see :func:`divergence_bound`; inf: no relative bound).
    progress : callable, optional
        Called with the fraction done, at most about 200 times a run.
    """

    _X_E, _Y_E, _TH_E = (COLUMNS.index(c) for c in ("x_e", "y_e", "theta_e"))
    _V, _W = COLUMNS.index("v_cmd"), COLUMNS.index("omega_cmd")
    _L, _R = COLUMNS.index("omega_left"), COLUMNS.index("omega_right")
    _FINITE = COLUMNS.index("saturated")  # the columns before it must be finite
    _X, _Y = COLUMNS.index("x"), COLUMNS.index("y")
    _XR, _YR = COLUMNS.index("x_ref"), COLUMNS.index("y_ref")
    _DV, _DW = COLUMNS.index("v"), COLUMNS.index("omega")

    def __init__(
        self,
        scenario: str,
        total: int,
        csv_path: Path | None = None,
        keep: int | None = None,
        bound: float = DIVERGENCE_BOUND,
        progress: Callable[[float], None] | None = None,
        relative: float = DIVERGENCE_FACTOR,
    ) -> None:
        self.scenario = scenario
        self.total = total
        self.bound = bound
        self.relative = relative
        self._box = [math.inf, -math.inf, math.inf, -math.inf]  # x min, x max, y min, y max
        self._driven = [math.nan, math.nan]
        self.diverged_at: float | None = None
        self._stride = 1 if keep is None or keep >= total else math.ceil((total - 1) / max(1, keep - 1))
        self._rows: list[tuple[float, ...]] = []
        self._saturated: list[bool] = []
        self._count = 0
        self._last: tuple[float, ...] | None = None
        self._last_saturated = False
        self._first_time = math.nan
        self._settled = [math.nan, math.nan, math.nan]  # time the band was last re-entered
        self._outside = [False, False, False]
        self._peaks = [0.0, 0.0, 0.0]
        self._progress = progress
        self._report_every = max(1, total // 200)
        self._path = csv_path
        self._stream: IO[str] | None = None
        if csv_path is not None:
            csv_path.parent.mkdir(parents=True, exist_ok=True)
            self._part = csv_path.with_name(csv_path.name + ".part")
            self._stream = self._part.open("w", newline="", encoding="utf-8")
            self._writer = csv.writer(self._stream)
            self._writer.writerow(COLUMNS)

    def add(self, row: tuple[float, ...], saturated: bool) -> bool:
        """Take the row of the next communication point; False when the run must stop (diverged)."""
        k = self._count
        self._count += 1
        if k == 0:
            self._first_time = row[0]
        if self._stream is not None:
            self._writer.writerow([repr(float(v)) for v in row])
        if k % self._stride == 0:
            self._rows.append(row)
            self._saturated.append(bool(saturated))
        self._last, self._last_saturated = row, bool(saturated)
        for i, (column, tolerance) in enumerate(
            ((self._X_E, SETTLING_TOLERANCE["x_e"]), (self._Y_E, SETTLING_TOLERANCE["y_e"]),
             (self._TH_E, SETTLING_TOLERANCE["theta_e"]))
        ):  # fmt: skip
            if self._outside[i]:
                self._settled[i] = row[0]  # the first row after one outside the band
            self._outside[i] = not abs(row[column]) <= tolerance
        self._peaks[0] = max(self._peaks[0], abs(row[self._V]))
        self._peaks[1] = max(self._peaks[1], abs(row[self._W]))
        self._peaks[2] = max(self._peaks[2], abs(row[self._L]), abs(row[self._R]))
        for i, column in enumerate((self._DV, self._DW)):
            value = abs(row[column])  # nan where not known (a log): never a peak
            if math.isfinite(value) and not value <= self._driven[i]:
                self._driven[i] = value
        if self._progress is not None and (k % self._report_every == 0 or k + 1 == self.total):
            self._progress(min(1.0, (k + 1) / self.total))
        finite = math.isfinite(sum(row[: self._FINITE]))  # v, omega after it may be nan (a log)
        if not (finite and math.hypot(row[self._X_E], row[self._Y_E]) <= self._bound_now(row, k)):
            self.diverged_at = row[0]
            return False
        return True

    def _bound_now(self, row: tuple[float, ...], k: int) -> float:
        """The divergence bound at this row (the reference so far and the AGV's start make the box)."""
        if math.isinf(self.relative):
            return self.bound
        box = self._box
        for x, y in ((row[self._XR], row[self._YR]),) + (((row[self._X], row[self._Y]),) if k == 0 else ()):
            if math.isfinite(x) and math.isfinite(y):
                box[:] = min(box[0], x), max(box[1], x), min(box[2], y), max(box[3], y)
        extent = math.hypot(box[1] - box[0], box[3] - box[2]) if box[0] <= box[1] else 0.0
        return divergence_bound(extent, self.relative, self.bound)

    def metrics(self) -> Metrics:
        """Settling times (the last return into the band; a non-finite error is outside it),
        peaks and final errors over every row added so far."""
        last = self._last
        if last is None:
            raise ValueError(f"{self.scenario}: the run has no rows")
        settling = [
            math.inf if outside else (self._first_time if math.isnan(t) else t)
            for t, outside in zip(self._settled, self._outside, strict=True)
        ]
        return Metrics(
            settling_x=settling[0], settling_y=settling[1], settling_theta=settling[2],
            peak_v=self._peaks[0], peak_omega=self._peaks[1], peak_wheel=self._peaks[2],
            final_x_e=float(last[self._X_E]), final_y_e=float(last[self._Y_E]),
            final_theta_e=float(last[self._TH_E]),
        )  # fmt: skip

    def result(self) -> SimulationResult:
        """The run as a result (and its CSV in place); the last row is always kept."""
        if self._last is not None and self._rows[-1] is not self._last:
            self._rows.append(self._last)
            self._saturated.append(self._last_saturated)
        if self._stream is not None and self._path is not None:
            self._stream.close()
            self._stream = None
            self._part.replace(self._path)
        return SimulationResult(
            self.scenario, np.asarray(self._rows, dtype=float), np.asarray(self._saturated, dtype=bool),
            self.diverged_at, self.metrics(), exact_driven=(self._driven[0], self._driven[1]),
        )  # fmt: skip

    def abort(self) -> None:
        """The run failed: close and remove the partial CSV."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None
            self._part.unlink(missing_ok=True)


def read_csv(path: Path) -> np.ndarray:
    """The numbers of a result CSV, checking its header is :data:`COLUMNS`."""
    with path.open(encoding="utf-8") as stream:
        header = stream.readline().strip().split(",")
    if tuple(header) != COLUMNS:
        raise ValueError(f"{path}: columns {header} are not {list(COLUMNS)}")
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def _within_caps(wheels: tuple[float, float], response: Any, vehicle: Vehicle) -> tuple[float, float]:
    """The tracker's wheel speeds as the gateway sends them: within the vehicle's speed and
    yaw-rate caps (:func:`~agvfmu.core.response.limit_command`), as wheel speeds again."""
    v, omega = body_velocity(*wheels, vehicle)
    v, omega, _ = limit_command(v, omega, response.speed_max, response.yaw_rate_max, abs, min, select_scalar)
    return wheel_speeds(float(v), float(omega), vehicle)


def simulate(
    scenario: Scenario,
    step: float | None = None,
    stop_time: float | None = None,
    recorder: Callable[[int], Recorder] | None = None,
    predict: bool | None = None,
) -> SimulationResult:
    """Run the closed loop in-process (reference, law and plant of :mod:`agvfmu.core`).

    Parameters
    ----------
    scenario : Scenario
        With a response, the plant is the channel model (:class:`~agvfmu.sim.rover.RoverPlant`).
    step : float, optional
        Communication step h, s (default: the scenario's).
    stop_time : float, optional
        s (default: the scenario's); a whole number of steps.
    recorder : callable, optional
        Makes the :class:`Recorder` for a run of that many rows (to stream a CSV, bound
        memory, show progress); by default every row is kept in memory.
    predict : bool, optional
        The tracker's delay prediction on or off (default: the scenario's ``predict``).

    Notes
    -----
    With prediction, the tracker is handed the pose predicted at t + lead
    (:meth:`~agvfmu.sim.scenarios.Scenario.make_prediction`) and the reference at t + lead;
    a row then holds that reference, the measured pose (as without prediction) and the
    tracker's errors (predicted pose against that reference), so its errors are those the
    law acts on. The row's wheel speeds are the tracker's; the plant is sent them mapped
    through the vehicle's delivery (gains, car-like steering, with the row's reference speed)
    and through the prediction's channel alignment, as the gateway sends its setpoints
    (:meth:`~agvfmu.sim.rover.TrackerPrediction.applied`).
    """
    h = scenario.step if step is None else step
    n = step_count(scenario.stop_time if stop_time is None else stop_time, h)
    reference = scenario.make_reference()
    gains = scenario.gains()
    vehicle = scenario.tracker_vehicle()
    plant = scenario.make_plant()
    prediction = scenario.make_prediction() if (scenario.predict if predict is None else predict) else None
    lead = 0.0 if prediction is None else prediction.lead
    response = scenario.response
    capped = response is not None and (response.speed_max > 0.0 or response.yaw_rate_max > 0.0)
    record = (recorder or (lambda total: Recorder(scenario.name, total)))(n + 1)
    t0 = 0.0
    try:
        for k in range(n + 1):
            t = t0 + k * h
            measured = plant.measured_pose
            if prediction is None:
                ref = reference.sample(t)
                seen = measured
            else:
                ref = reference.sample(t + lead)
                seen = prediction.predict(measured, t)
            out = track(ref, *seen, gains, vehicle)
            x, y, theta = measured
            v, omega = plant.velocity
            row = (
                t, ref.x, ref.y, ref.theta, ref.v, ref.omega, x, y, theta,
                out.x_e, out.y_e, out.theta_e, out.v_cmd, out.omega_cmd,
                out.omega_left, out.omega_right, float(out.saturated), v, omega,
            )  # fmt: skip
            if not record.add(row, out.saturated):
                break
            if k < n:
                wheels = (out.omega_left, out.omega_right)
                if capped:
                    wheels = _within_caps(wheels, scenario.response, vehicle)
                if prediction is not None:
                    wheels = prediction.applied(t, *wheels, ref)
                plant.step(t, h, *wheels)
    except BaseException:
        record.abort()
        raise
    return record.result()
