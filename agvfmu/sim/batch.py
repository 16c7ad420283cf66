"""The closed loop for N runs at once, vectorised over runs (the batch simulator).

Each run has its own gains, tracker geometry and wheel limit, initial pose, reference and
plant options. Every step evaluates the same core functions the per-run simulation
(:func:`agvfmu.simulation.simulate`) uses, on numpy arrays of shape (N,): the reference's own
``sample`` (or, for many constant-curvature references, its closed form through
:func:`~agvfmu.core.kinematics.arc_displacement`), :func:`~agvfmu.core.law.track` (so the
one :func:`~agvfmu.core.law.law_equations`, wheel speeds and wheel-speed limit), and
:class:`BatchPlant`, the same model as :class:`~agvfmu.core.plant.DiffDrivePlant` (motor
limit, dead time with its switching instants hit exactly, first-order lag, acceleration
limit, internal step) written over arrays, with the same wheel response
(:func:`~agvfmu.core.plant.wheel_response`) and dead-time schedule
(:func:`~agvfmu.core.plant.follow_dead_time`). Without noise it agrees with the per-run
simulation run by run to rounding: ``tests/test_batch.py`` asks 1e-9; the largest difference
measured on its runs was 7.8e-14 (per-run gains and starts in one batch), and 0 on its
thirteen-scenario family.

Measurement noise: the per-run plant draws it from ``random.Random(noise_seed).gauss``; the
batch draws it from one numpy generator seeded with all runs' ``noise_seed`` values. The noise
has the same distribution (Gaussian, the same standard deviations, a new sample after every
step), not the same sample values, and a run's noise depends on the batch it is in.

A run that diverges (a non-finite command or pose, or a pose error beyond
:data:`agvfmu.sim.simulation.DIVERGENCE_BOUND`, the per-run loops' bound) is flagged in
:attr:`BatchResult.diverged`; from then on its wheel commands are held at zero so the other
runs are not disturbed, and its metrics mean nothing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..core import ConstantCurvature, PlantOptions, ReferenceSample, track, wheel_speeds
from ..core.kinematics import arc_displacement, body_velocity
from ..core.plant import follow_dead_time, wheel_response
from ..core.trajectory import Reference
from .scenarios import Scenario
from .simulation import COLUMNS, DIVERGENCE_BOUND, SETTLING_TOLERANCE, Metrics, SimulationResult, step_count

__all__ = [
    "BatchGains",
    "BatchVehicle",
    "BatchRuns",
    "BatchPlant",
    "BatchResult",
    "simulate_batch",
]

_OPTION_KEYS = tuple(f.name for f in dataclasses.fields(PlantOptions))


class BatchGains(NamedTuple):
    """k1..k4 as arrays of shape (N,): what :func:`~agvfmu.core.law.track` reads of a Gains."""

    k1: np.ndarray
    k2: np.ndarray
    k3: np.ndarray
    k4: np.ndarray


class BatchVehicle(NamedTuple):
    """Wheel radius (m), track width (m) and wheel-speed limit (rad/s, 0 = none), shape (N,)."""

    wheel_radius: np.ndarray
    track_width: np.ndarray
    wheel_speed_max: np.ndarray


def _column(values: Any, n: int, name: str) -> np.ndarray:
    array = np.broadcast_to(np.asarray(values, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite for every run")
    return array


@dataclass(frozen=True)
class BatchRuns:
    """N closed-loop runs, as arrays of shape (N,) (or (N, 4), (N, 3)) and a few references.

    Attributes
    ----------
    references : tuple of Reference
        The distinct references; run i follows ``references[reference_index[i]]``.
    reference_index : numpy.ndarray of int, shape (N,)
    gains : numpy.ndarray, shape (N, 4)
        k1..k4 of each run, > 0.
    tracker : BatchVehicle
        The tracker's geometry and wheel-speed limit of each run.
    pose0 : numpy.ndarray, shape (N, 3)
        Initial pose x0 (m), y0 (m), theta0 (rad).
    plant_geometry : numpy.ndarray, shape (N, 2)
        The plant's wheel radius and track width, m.
    options : dict of str to numpy.ndarray
        Each :class:`~agvfmu.core.plant.PlantOptions` field, shape (N,).
    """

    references: tuple[Reference, ...]
    reference_index: np.ndarray
    gains: np.ndarray
    tracker: BatchVehicle
    pose0: np.ndarray
    plant_geometry: np.ndarray
    options: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        n = self.size
        if self.gains.shape != (n, 4) or self.pose0.shape != (n, 3) or self.plant_geometry.shape != (n, 2):
            raise ValueError("gains, pose0 and plant_geometry must have shapes (N, 4), (N, 3), (N, 2)")
        if not (np.all(np.isfinite(self.gains)) and np.all(self.gains > 0.0)):
            raise ValueError("gains k1..k4 must be finite and > 0 for every run")
        if not np.all(np.isfinite(self.pose0)):
            raise ValueError("pose0 must be finite for every run")
        if not (np.all(self.tracker.wheel_radius > 0.0) and np.all(self.tracker.track_width > 0.0)):
            raise ValueError("wheel_radius and track_width must be > 0 for every run")
        if not np.all(self.plant_geometry > 0.0):
            raise ValueError("the plant's wheel_radius and track_width must be > 0 for every run")
        for key in _OPTION_KEYS:
            values = self.options[key]
            if values.shape != (n,) or not np.all(np.isfinite(values)):
                raise ValueError(f"plant option {key} must be finite, shape (N,)")
            if key not in ("v0", "omega0") and np.any(values < 0.0):
                raise ValueError(f"plant option {key} must be >= 0 for every run")
        if np.any(self.options["internal_step"] <= 0.0):
            raise ValueError("plant option internal_step must be > 0 for every run")
        if np.any(self.reference_index < 0) or np.any(self.reference_index >= len(self.references)):
            raise ValueError("reference_index out of range")

    @property
    def size(self) -> int:
        """Number of runs N."""
        return int(self.reference_index.shape[0])

    @classmethod
    def from_scenarios(cls, scenarios: Sequence[Scenario]) -> BatchRuns:
        """One run per scenario, each with all of its own parameters."""
        if not scenarios:
            raise ValueError("a batch needs at least one run")
        distinct: dict[Reference, int] = {}
        index = [distinct.setdefault(s.make_reference(), len(distinct)) for s in scenarios]
        table = lambda section, keys: np.array(  # noqa: E731
            [[float(getattr(s, section)[k]) for k in keys] for s in scenarios], dtype=float
        ).reshape(len(scenarios), len(keys))
        tracker = table("tracker", ("wheel_radius", "track_width", "wheel_speed_max"))
        options = table("plant", _OPTION_KEYS)
        return cls(
            references=tuple(distinct),
            reference_index=np.asarray(index, dtype=np.intp),
            gains=table("tracker", ("k1", "k2", "k3", "k4")),
            tracker=BatchVehicle(tracker[:, 0], tracker[:, 1], tracker[:, 2]),
            pose0=table("plant", ("x0", "y0", "theta0")),
            plant_geometry=table("plant", ("wheel_radius", "track_width")),
            options={k: options[:, i] for i, k in enumerate(_OPTION_KEYS)},
        )

    @classmethod
    def like(
        cls,
        scenario: Scenario,
        gains: Any = None,
        pose0: Any = None,
        n: int | None = None,
    ) -> BatchRuns:
        """Runs of one scenario, with per-run gains (N, 4) and/or initial poses (N, 3).

        Everything not given is the scenario's, for every run. ``n`` is needed only when
        neither array is given.
        """
        shapes = [np.shape(a)[0] for a in (gains, pose0) if a is not None]
        size = shapes[0] if shapes else n
        if size is None or size < 1 or any(s != size for s in shapes):
            raise ValueError("gains and pose0 must have the same number of rows (or give n)")
        tracker, plant = scenario.tracker, scenario.plant
        k = np.asarray([tracker[f"k{i}"] for i in range(1, 5)] if gains is None else gains, dtype=float)
        p = np.asarray([plant[key] for key in ("x0", "y0", "theta0")] if pose0 is None else pose0, float)
        return cls(
            references=(scenario.make_reference(),),
            reference_index=np.zeros(size, dtype=np.intp),
            gains=np.broadcast_to(k, (size, 4)).copy(),
            tracker=BatchVehicle(
                *(
                    _column(tracker[key], size, key)
                    for key in ("wheel_radius", "track_width", "wheel_speed_max")
                )
            ),
            pose0=np.broadcast_to(p, (size, 3)).copy(),
            plant_geometry=np.stack(
                [_column(plant[key], size, key) for key in ("wheel_radius", "track_width")], 1
            ),
            options={key: _column(plant[key], size, key) for key in _OPTION_KEYS},
        )


class _ReferenceTable:
    """Samples every distinct reference at t and spreads the samples to the runs."""

    def __init__(self, references: tuple[Reference, ...], index: np.ndarray) -> None:
        self.references = references
        self.index = index
        self.single = len(references) == 1
        self.constant = [i for i, r in enumerate(references) if isinstance(r, ConstantCurvature)]
        self.others = [i for i, r in enumerate(references) if not isinstance(r, ConstantCurvature)]
        cc = [references[i] for i in self.constant]
        self.cc = {name: np.array([getattr(r, name) for r in cc]) for name in ConstantCurvature.__slots__}

    def sample(self, t: float) -> ReferenceSample:
        if self.single:
            return self.references[0].sample(t)
        table = np.empty((7, len(self.references)))
        if self.constant:
            cc = self.cc
            tau = t - cc["t0"]
            dx, dy = arc_displacement(cc["theta0"], cc["v"] * tau, cc["omega"] * tau)
            rows = (cc["x0"] + dx, cc["y0"] + dy, cc["theta0"] + cc["omega"] * tau, cc["v"], cc["omega"])
            for row, values in enumerate(rows):
                table[row, self.constant] = values
            table[5:, self.constant] = 0.0
        for i in self.others:
            table[:, i] = self.references[i].sample(t)
        return ReferenceSample(*table[:, self.index])


class BatchPlant:
    """N differential-drive plants on one time grid t_k = t0 + k h, vectorised over runs.

    The model of :class:`~agvfmu.core.plant.DiffDrivePlant`, step for step: each wheel
    command is clipped to the motor limit and acts ``dead_time`` after it is given (until the
    first acts, the initial wheel speeds are the target); in between, each wheel follows its
    target through the lag and acceleration limit on an internal grid of at most
    ``internal_step``, and the pose moves along the exact arc of the mean wheel speeds of
    each internal step. The dead-time schedule (which command acts when, and the split of a
    step at a switching instant) is :func:`~agvfmu.core.plant.follow_dead_time`, the one the
    scalar plant runs, here on arrays: commands are kept in a ring and ``active[i]`` is the
    index of the command run i's wheels follow (-1: the initial wheel speeds).
    """

    def __init__(self, runs: BatchRuns, t0: float, h: float, rng: np.random.Generator) -> None:
        o = runs.options
        self.n = runs.size
        self.t0, self.h = t0, h
        self.vehicle = BatchVehicle(
            runs.plant_geometry[:, 0], runs.plant_geometry[:, 1], o["wheel_speed_max"]
        )
        self.x, self.y, self.theta = (runs.pose0[:, i].copy() for i in range(3))
        self.limit, self.lag, self.accel = o["wheel_speed_max"], o["wheel_lag"], o["wheel_accel_max"]
        self.dead_time, self.internal_step = o["dead_time"], o["internal_step"]
        self.dynamics = (self.lag > 0.0) | (self.accel > 0.0)
        self.some_lag, self.some_accel = bool(np.any(self.lag > 0.0)), bool(np.any(self.accel > 0.0))
        self.ideal = not (np.any(self.dynamics) or np.any(self.dead_time > 0.0))
        left, right = wheel_speeds(o["v0"], o["omega0"], self.vehicle)
        self.wheels = (left, right)
        self.initial = (left.copy(), right.copy())
        # ring of the commands given but maybe not yet acting
        self.ring_size = int(np.max(np.ceil(self.dead_time / h))) + 3
        self.ring = np.zeros((2, self.ring_size, self.n))
        self.active = np.full(self.n, -1, dtype=np.int64)
        self._given = -1  # index of the latest command given
        self._due: np.ndarray | None = None  # acting time of command active + 1, s
        self.columns = np.arange(self.n)
        self.noise_std = np.stack([o["noise_position_std"], o["noise_position_std"], o["noise_heading_std"]])
        self.noisy = bool(np.any(self.noise_std > 0.0))
        self.rng = rng
        self.noise = np.zeros((3, self.n))
        self._sample_noise()

    def _sample_noise(self) -> None:
        if self.noisy:
            self.noise = self.rng.standard_normal((3, self.n)) * self.noise_std

    @property
    def measured_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose as the sensor reports it (true pose plus this instant's noise), m, m, rad."""
        if not self.noisy:
            return self.x, self.y, self.theta
        return self.x + self.noise[0], self.y + self.noise[1], self.theta + self.noise[2]

    def _acts_at(self, j: np.ndarray) -> np.ndarray:
        return (self.t0 + j * self.h) + self.dead_time

    def _target(self) -> tuple[np.ndarray, np.ndarray]:
        slot = self.active % self.ring_size
        started = self.active >= 0
        left = np.where(started, self.ring[0, slot, self.columns], self.initial[0])
        right = np.where(started, self.ring[1, slot, self.columns], self.initial[1])
        return left, right

    def step(self, k: int, omega_left: np.ndarray, omega_right: np.ndarray) -> None:
        """Advance from t_k to t_k + h with the wheel commands (rad/s, shape (N,)) given at t_k."""
        limit = self.limit
        if np.any(limit > 0.0):
            bound = np.where(limit > 0.0, limit, np.inf)
            omega_left = np.clip(omega_left, -bound, bound)
            omega_right = np.clip(omega_right, -bound, bound)
        t = self.t0 + k * self.h
        end = t + self.h
        if self.ideal:
            self.wheels = (omega_left, omega_right)
            self._move(omega_left, omega_right, np.full(self.n, end - t), None)
            self._sample_noise()
            return
        self.ring[0, k % self.ring_size] = omega_left
        self.ring[1, k % self.ring_size] = omega_right
        self._given, self._due = k, None
        follow_dead_time(
            t, end, self.h, self._next_due, self._promote, self._advance,
            np.any, np.minimum, np.where,
        )  # fmt: skip
        self._sample_noise()

    def _next_due(self) -> np.ndarray:
        if self._due is None:  # changes only when a command is given or promoted
            following = self.active + 1
            self._due = np.where(following <= self._given, self._acts_at(following), np.inf)
        return self._due

    def _promote(self, due: np.ndarray) -> None:
        self.active += due
        self._due = None

    def _advance(self, dt: np.ndarray, mask: np.ndarray | None) -> None:
        if mask is not None and bool(np.all(mask)):
            mask = None  # every run moves: no masking needed
        target = np.stack(self._target())
        substeps = np.where(self.dynamics, np.maximum(1.0, np.ceil(dt / self.internal_step - 1e-9)), 1.0)
        if mask is not None:
            substeps = np.where(mask, substeps, 0.0)
        sub = dt / np.maximum(substeps, 1.0)
        every_run = int(np.min(substeps))  # substeps all runs take: no mask needed for them
        wheels = np.stack(self.wheels)  # (2, N): left and right at once
        for i in range(int(np.max(substeps))):
            acting = None if i < every_run else substeps > i
            new, mean = wheel_response(
                wheels, target, sub, self.lag, self.accel, np.exp, np.copysign, np.where,
                self.some_lag, self.some_accel,
            )  # fmt: skip
            self._move(mean[0], mean[1], sub, acting)
            wheels = new if acting is None else np.where(acting, new, wheels)
        self.wheels = (wheels[0], wheels[1])

    def _move(self, left: np.ndarray, right: np.ndarray, dt: np.ndarray, mask: np.ndarray | None) -> None:
        v, omega = body_velocity(left, right, self.vehicle)
        dx, dy = arc_displacement(self.theta, v * dt, omega * dt)
        turn = omega * dt
        if mask is not None:
            dx, dy, turn = np.where(mask, dx, 0.0), np.where(mask, dy, 0.0), np.where(mask, turn, 0.0)
        self.x = self.x + dx
        self.y = self.y + dy
        self.theta = self.theta + turn


@dataclass(frozen=True)
class BatchResult:
    """Metrics of N runs, arrays of shape (N,); trajectories too when asked for.

    Attributes
    ----------
    time : numpy.ndarray, shape (n + 1,)
        The communication points t_k, s.
    settling_x, settling_y, settling_theta : numpy.ndarray
        As :meth:`agvfmu.sim.simulation.Recorder.metrics` (the last return into the band of
        ``SETTLING_TOLERANCE``; a non-finite error counts as outside it), s; inf if never settled.
    iae_x, iae_y, iae_theta : numpy.ndarray
        Integrals of |x_e| (m s), |y_e| (m s), |theta_e| (rad s) over the run, trapezoidal rule
        over the communication points.
    effort : numpy.ndarray
        Integral over the run of the squared deviation of the applied wheel speeds from the
        reference's own wheel speeds, (omega_L - omega_L,ref)^2 + (omega_R - omega_R,ref)^2,
        trapezoidal, (rad/s)^2 s. The feed-forward that any tracker must apply costs nothing.
    peak_v, peak_omega : numpy.ndarray
        Largest |v_cmd| (m/s) and |omega_cmd| (rad/s), what the law asked for.
    peak_wheel : numpy.ndarray
        Largest applied wheel speed max(|omega_left|, |omega_right|), rad/s.
    saturation_time : numpy.ndarray
        Time during which the tracker's wheel-speed limit scaled the applied command, s
        (h for every step whose command was saturated).
    final_x_e, final_y_e, final_theta_e : numpy.ndarray
        Errors at the last communication point.
    diverged : numpy.ndarray of bool
    trajectories : numpy.ndarray or None
        Shape (N, n + 1, len(COLUMNS)) when kept: run i's rows as :class:`SimulationResult`.
    saturated : numpy.ndarray or None
        Shape (N, n + 1), the tracker's saturation flags, when trajectories are kept.
    """

    time: np.ndarray
    settling_x: np.ndarray
    settling_y: np.ndarray
    settling_theta: np.ndarray
    iae_x: np.ndarray
    iae_y: np.ndarray
    iae_theta: np.ndarray
    effort: np.ndarray
    peak_v: np.ndarray
    peak_omega: np.ndarray
    peak_wheel: np.ndarray
    saturation_time: np.ndarray
    final_x_e: np.ndarray
    final_y_e: np.ndarray
    final_theta_e: np.ndarray
    diverged: np.ndarray
    trajectories: np.ndarray | None = None
    saturated: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(self.diverged.shape[0])

    @property
    def settling(self) -> np.ndarray:
        """Time after which all three errors stay in their band, s."""
        return np.maximum(np.maximum(self.settling_x, self.settling_y), self.settling_theta)

    def metrics(self, i: int) -> Metrics:
        """Run i's metrics in the per-run simulation's form."""
        return Metrics(*(float(getattr(self, f.name)[i]) for f in dataclasses.fields(Metrics)))

    def run(self, i: int, name: str = "batch") -> SimulationResult:
        """Run i as a :class:`SimulationResult` (needs ``keep_trajectories=True``)."""
        if self.trajectories is None or self.saturated is None:
            raise ValueError("the batch was simulated without keep_trajectories=True")
        return SimulationResult(name, self.trajectories[i], self.saturated[i])


def _settling(last_outside: np.ndarray, time: np.ndarray) -> np.ndarray:
    n = time.size - 1
    after = np.minimum(last_outside + 1, n)
    return np.where(last_outside < 0, time[0], np.where(last_outside >= n, math.inf, time[after]))


def simulate_batch(
    runs: BatchRuns,
    step: float,
    stop_time: float,
    keep_trajectories: bool = False,
    noise_seed: int | None = None,
) -> BatchResult:
    """Run N closed loops at once on t_k = k h, k = 0..n, as :func:`agvfmu.simulation.simulate` does.

    Parameters
    ----------
    runs : BatchRuns
    step : float
        Communication step h, s.
    stop_time : float
        s, a whole number of steps.
    keep_trajectories : bool
        Keep every run's rows (N x (n + 1) x 16 floats: mind the memory for large N).
    noise_seed : int, optional
        Seed of the batch's noise generator (default: from the runs' ``noise_seed`` values).
    """
    h = float(step)
    n = step_count(stop_time, h)
    size = runs.size
    seed = noise_seed if noise_seed is not None else [int(s) for s in runs.options["noise_seed"]]
    plant = BatchPlant(runs, 0.0, h, np.random.default_rng(seed))
    reference = _ReferenceTable(runs.references, runs.reference_index)
    gains = BatchGains(*(runs.gains[:, i].copy() for i in range(4)))
    vehicle = runs.tracker
    time = 0.0 + np.arange(n + 1) * h
    band = (SETTLING_TOLERANCE["x_e"], SETTLING_TOLERANCE["y_e"], SETTLING_TOLERANCE["theta_e"])
    last_outside = np.full((3, size), -1, dtype=np.int64)
    iae = np.zeros((3, size))
    effort = np.zeros(size)
    peak_v, peak_omega, peak_wheel = np.zeros(size), np.zeros(size), np.zeros(size)
    saturated_steps = np.zeros(size)
    diverged = np.zeros(size, dtype=bool)
    rows = np.empty((size, n + 1, len(COLUMNS))) if keep_trajectories else None
    flags = np.empty((size, n + 1), dtype=bool) if keep_trajectories else None
    with np.errstate(all="ignore"):
        for k in range(n + 1):
            t = 0.0 + k * h
            ref = reference.sample(t)
            x, y, theta = plant.measured_pose
            out = track(ref, x, y, theta, gains, vehicle)
            errors = np.stack(np.broadcast_arrays(out.x_e, out.y_e, out.theta_e))
            outside = ~(np.abs(errors) <= np.asarray(band)[:, None])
            last_outside = np.where(outside, k, last_outside)
            ref_left, ref_right = wheel_speeds(ref.v, ref.omega, vehicle)
            abs_errors = np.abs(errors)
            deviation = (out.omega_left - ref_left) ** 2 + (out.omega_right - ref_right) ** 2
            weight = 0.5 * h if k in (0, n) else h
            iae += weight * abs_errors
            effort += weight * deviation
            peak_v = np.fmax(peak_v, np.abs(out.v_cmd))
            peak_omega = np.fmax(peak_omega, np.abs(out.omega_cmd))
            peak_wheel = np.fmax(peak_wheel, np.maximum(np.abs(out.omega_left), np.abs(out.omega_right)))
            if rows is not None and flags is not None:
                v, omega = body_velocity(*plant.wheels, plant.vehicle)
                columns = (
                    t, ref.x, ref.y, ref.theta, ref.v, ref.omega, x, y, theta,
                    out.x_e, out.y_e, out.theta_e, out.v_cmd, out.omega_cmd,
                    out.omega_left, out.omega_right, out.saturated, v, omega,
                )  # fmt: skip
                for c, values in enumerate(columns):
                    rows[:, k, c] = values
                flags[:, k] = out.saturated
            finite = np.isfinite(out.omega_left) & np.isfinite(out.omega_right)
            diverged |= ~finite | (np.hypot(errors[0], errors[1]) > DIVERGENCE_BOUND)
            if k < n:
                saturated_steps += out.saturated
                left = np.where(diverged, 0.0, out.omega_left)
                right = np.where(diverged, 0.0, out.omega_right)
                plant.step(k, left, right)
    final = errors
    return BatchResult(
        time=time,
        settling_x=_settling(last_outside[0], time),
        settling_y=_settling(last_outside[1], time),
        settling_theta=_settling(last_outside[2], time),
        iae_x=iae[0],
        iae_y=iae[1],
        iae_theta=iae[2],
        effort=effort,
        peak_v=peak_v,
        peak_omega=peak_omega,
        peak_wheel=peak_wheel,
        saturation_time=saturated_steps * h,
        final_x_e=final[0].copy(),
        final_y_e=final[1].copy(),
        final_theta_e=final[2].copy(),
        diverged=diverged,
        trajectories=rows,
        saturated=flags,
    )
