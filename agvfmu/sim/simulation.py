"""The closed loop in-process (no FMUs), the result table both simulations share, and metrics.

The loop is the one the co-simulation master runs through the FMUs, in the same order: at
t_k = t0 + k h the reference and the measured pose at t_k give the command, which the plant
holds over [t_k, t_k + h]. The row at t_k records the reference, the measured pose, the errors
and the command of t_k, so both simulations produce the same CSV.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import track
from .scenarios import Scenario

__all__ = [
    "COLUMNS",
    "SETTLING_TOLERANCE",
    "SimulationResult",
    "Metrics",
    "step_count",
    "simulate",
    "settling_time",
]

COLUMNS = (
    "time",
    "x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref",
    "x", "y", "theta",
    "x_e", "y_e", "theta_e",
    "v_cmd", "omega_cmd",
    "omega_left", "omega_right",
)  # fmt: skip
"""The CSV columns, in order."""

SETTLING_TOLERANCE = {"x_e": 0.02, "y_e": 0.02, "theta_e": 0.02}
"""Band (m, m, rad) the errors must stay in for a run to count as settled."""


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


def settling_time(time: np.ndarray, error: np.ndarray, tolerance: float) -> float:
    """First time after which |error| stays within ``tolerance``; inf if it never does."""
    outside = np.flatnonzero(np.abs(error) > tolerance)
    if outside.size == 0:
        return float(time[0])
    last = outside[-1]
    return float(time[last + 1]) if last + 1 < time.size else math.inf


@dataclass(frozen=True)
class Metrics:
    """What the paper's table compares, measured on one run."""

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

    def __getitem__(self, column: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(column)]

    def metrics(self) -> Metrics:
        t = self["time"]
        return Metrics(
            settling_x=settling_time(t, self["x_e"], SETTLING_TOLERANCE["x_e"]),
            settling_y=settling_time(t, self["y_e"], SETTLING_TOLERANCE["y_e"]),
            settling_theta=settling_time(t, self["theta_e"], SETTLING_TOLERANCE["theta_e"]),
            peak_v=float(np.max(np.abs(self["v_cmd"]))),
            peak_omega=float(np.max(np.abs(self["omega_cmd"]))),
            peak_wheel=float(np.max(np.maximum(np.abs(self["omega_left"]), np.abs(self["omega_right"])))),
            final_x_e=float(self["x_e"][-1]),
            final_y_e=float(self["y_e"][-1]),
            final_theta_e=float(self["theta_e"][-1]),
        )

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


def read_csv(path: Path) -> np.ndarray:
    """The numbers of a result CSV, checking its header is :data:`COLUMNS`."""
    with path.open(encoding="utf-8") as stream:
        header = stream.readline().strip().split(",")
    if tuple(header) != COLUMNS:
        raise ValueError(f"{path}: columns {header} are not {list(COLUMNS)}")
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def simulate(
    scenario: Scenario, step: float | None = None, stop_time: float | None = None
) -> SimulationResult:
    """Run the closed loop in-process (reference, law and plant of :mod:`agvfmu.core`).

    Parameters
    ----------
    scenario : Scenario
    step : float, optional
        Communication step h, s (default: the scenario's).
    stop_time : float, optional
        s (default: the scenario's); a whole number of steps.
    """
    h = scenario.step if step is None else step
    n = step_count(scenario.stop_time if stop_time is None else stop_time, h)
    reference = scenario.make_reference()
    gains = scenario.gains()
    vehicle = scenario.tracker_vehicle()
    plant = scenario.make_plant()
    rows: list[tuple[float, ...]] = []
    saturated: list[bool] = []
    t0 = 0.0
    for k in range(n + 1):
        t = t0 + k * h
        ref = reference.sample(t)
        x, y, theta = plant.measured_pose
        out = track(ref, x, y, theta, gains, vehicle)
        rows.append((
            t, ref.x, ref.y, ref.theta, ref.v, ref.omega, x, y, theta,
            out.x_e, out.y_e, out.theta_e, out.v_cmd, out.omega_cmd,
            out.omega_left, out.omega_right,
        ))  # fmt: skip
        saturated.append(out.saturated)
        if k < n:
            plant.step(t, h, out.omega_left, out.omega_right)
    return SimulationResult.from_rows(scenario.name, rows, saturated)
