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

Vehicle responses and prediction: a run with a :class:`~agvfmu.core.response.Response`
(``BatchRuns.responses``) drives :class:`BatchRover`, the twin of
:class:`~agvfmu.core.response.RoverModel` over arrays (the same
:func:`~agvfmu.core.response.setpoint_response` per channel, the same
:func:`~agvfmu.core.plant.follow_dead_time` over both channels' queues, the same
:func:`~agvfmu.core.response.delivered_yaw_rate`), behind the plant's motor limit, its pose
reported ``pose_delay`` late, as :class:`~agvfmu.sim.rover.RoverPlant` does. A run with
``BatchRuns.predict`` is tracked as :func:`~agvfmu.sim.simulation.simulate` tracks with
prediction: :class:`BatchPrediction` runs the predictor's lead model as a second
:class:`BatchRover` fed with the applied commands, keeps a ring of its poses on the grid, and
puts its motion from ``t - horizon`` to ``t`` (:func:`~agvfmu.core.response.relative_pose`)
on the measured pose (:func:`~agvfmu.core.response.compose_pose`); the reference is sampled
at ``t + lead``. As in the per-run loop and the gateway, in the same order, the applied command
is first mapped through the vehicle's delivery (:func:`~agvfmu.core.response.command_equations`,
the equations of :func:`~agvfmu.core.response.command_for`, on arrays), the predictor fed the
mapped command, and the quicker channel's command held back to the slower channel's dead time
(a ring of past commands); the predictor's model is the aligned response. Pose delays,
prediction horizons and the alignment's holds must be whole numbers of steps here (the rings
hold grid values); the per-run loop takes any.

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
import numpy.typing as npt

from ..core import ConstantCurvature, PlantOptions, ReferenceSample, Response, track, wheel_speeds
from ..core.kinematics import arc_displacement, body_velocity
from ..core.plant import follow_dead_time, wheel_response
from ..core.response import (
    ChannelAlignment,
    clip_setpoint,
    command_equations,
    compose_pose,
    delivered_yaw_rate,
    limit_command,
    relative_pose,
    setpoint_response,
    speed_trim,
)
from ..core.trajectory import Reference
from .scenarios import Scenario
from .simulation import COLUMNS, DIVERGENCE_BOUND, SETTLING_TOLERANCE, Metrics, SimulationResult, step_count

__all__ = [
    "BatchGains",
    "BatchVehicle",
    "BatchRuns",
    "BatchPlant",
    "BatchRover",
    "BatchRoverPlant",
    "BatchPrediction",
    "BatchResult",
    "simulate_batch",
]

_OPTION_KEYS = tuple(f.name for f in dataclasses.fields(PlantOptions))
_RESPONSE_KEYS = tuple(f.name for f in dataclasses.fields(Response))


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
    responses : tuple of Response, or None
        Each run's vehicle response (the plant is then :class:`BatchRoverPlant`); None: the
        wheel plant :class:`BatchPlant` for every run.
    predict : numpy.ndarray of bool, shape (N,), or None
        The runs whose tracker predicts over the delay (None: none does).
    models : tuple of Response, or None
        Each run's tracker's model of its vehicle (the predictor's and the command mapping's)
        where it differs from the vehicle's true response (a tuning family's mismatch: the
        identified vehicle against a vehicle that delivers other than identified); None: the
        responses themselves.
    """

    references: tuple[Reference, ...]
    reference_index: np.ndarray
    gains: np.ndarray
    tracker: BatchVehicle
    pose0: np.ndarray
    plant_geometry: np.ndarray
    options: dict[str, np.ndarray]
    responses: tuple[Response, ...] | None = None
    predict: np.ndarray | None = None
    models: tuple[Response, ...] | None = None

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
        if self.responses is not None and len(self.responses) != n:
            raise ValueError("responses must hold one Response per run")
        if self.predict is not None and self.predict.shape != (n,):
            raise ValueError("predict must have shape (N,)")
        if self.models is not None and (self.responses is None or len(self.models) != n):
            raise ValueError("models must hold one Response per run, beside the responses")

    def predictor_responses(self) -> tuple[Response, ...]:
        """Each run's predictor model: its model, else its response, else its plant options' response."""
        if self.models is not None:
            return self.models
        if self.responses is not None:
            return self.responses
        return tuple(
            Response.from_plant(PlantOptions(**self._plant_options(i)), float(self.plant_geometry[i, 0]))
            for i in range(self.size)
        )

    def _plant_options(self, i: int) -> dict[str, Any]:
        """Run i's PlantOptions as keywords: floats all, noise_seed too (a whole number, which
        PlantOptions checks); str -> Any because mypy checks a ** mapping's value type against every
        field, and noise_seed is declared an int."""
        return {k: float(self.options[k][i]) for k in _OPTION_KEYS}

    @property
    def size(self) -> int:
        """Number of runs N."""
        return int(self.reference_index.shape[0])

    @classmethod
    def from_scenarios(cls, scenarios: Sequence[Scenario]) -> BatchRuns:
        """One run per scenario, each with all of its own parameters (response and prediction too)."""
        if not scenarios:
            raise ValueError("a batch needs at least one run")
        with_response = [s.response is not None for s in scenarios]
        if any(with_response) and not all(with_response):
            raise ValueError("a batch's runs must all have a vehicle response or none")
        distinct: dict[Reference, int] = {}
        index = [distinct.setdefault(s.make_reference(), len(distinct)) for s in scenarios]

        def table(section: str, keys: Sequence[str]) -> npt.NDArray[np.float64]:
            return np.array(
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
            responses=tuple(s.response for s in scenarios) if all(with_response) else None,  # type: ignore[misc]
            predict=np.array([s.predict for s in scenarios]) if any(s.predict for s in scenarios) else None,
        )

    @classmethod
    def like(
        cls,
        scenario: Scenario,
        gains: Any = None,
        pose0: Any = None,
        n: int | None = None,
        responses: Sequence[Response] | None = None,
        predict: bool | None = None,
        models: Sequence[Response] | None = None,
    ) -> BatchRuns:
        """Runs of one scenario, with per-run gains (N, 4), initial poses (N, 3), responses (N).

        Everything not given is the scenario's, for every run (its response, its ``predict``
        unless ``predict`` is given). ``n`` is needed only when none of them is given.
        """
        shapes = [np.shape(a)[0] for a in (gains, pose0) if a is not None]
        if responses is not None:
            shapes.append(len(responses))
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
            responses=(
                tuple(responses)
                if responses is not None
                else (scenario.response,) * size
                if scenario.response is not None
                else None
            ),
            predict=np.full(size, True) if (scenario.predict if predict is None else predict) else None,
            models=None if models is None else tuple(models),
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

    def sample_at(self, t: float, offset: np.ndarray | None) -> ReferenceSample:
        """The runs' samples at t + offset (s, shape (N,); None: at t for every run)."""
        if offset is None:
            return self.sample(t)
        values = np.unique(offset)
        if values.size == 1:
            return self.sample(t + float(values[0]))
        table = np.empty((7, offset.size))
        for value in values:
            where = offset == value
            sample = self.sample(t + float(value))
            for row, column in enumerate(sample):
                table[row, where] = column if np.ndim(column) == 0 else np.asarray(column)[where]
        return ReferenceSample(*table)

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
        self.noise = _PoseNoise(o, rng)

    def measured(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose reported at t_k: :attr:`measured_pose` (the wheel plant has no pose delay)."""
        return self.measured_pose

    @property
    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Body speed (m/s) and yaw rate (rad/s) of the wheels' current speeds."""
        return body_velocity(*self.wheels, self.vehicle)

    @property
    def measured_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose as the sensor reports it (true pose plus this instant's noise), m, m, rad."""
        if not self.noise.noisy:
            return self.x, self.y, self.theta
        return self.x + self.noise.values[0], self.y + self.noise.values[1], self.theta + self.noise.values[2]

    def _acts_at(self, j: np.ndarray) -> npt.NDArray[np.float64]:
        acts: npt.NDArray[np.float64] = (self.t0 + j * self.h) + self.dead_time  # s
        return acts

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
            self.noise.sample()
            return
        self.ring[0, k % self.ring_size] = omega_left
        self.ring[1, k % self.ring_size] = omega_right
        self._given, self._due = k, None
        follow_dead_time(
            t, end, self.h, self._next_due, self._promote, self._advance,
            np.any, np.minimum, np.where,
        )  # fmt: skip
        self.noise.sample()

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


class _ResponseArrays:
    """The fields of N :class:`~agvfmu.core.response.Response` objects as arrays of shape (N,)."""

    # one per Response field (set by __init__ from the field names)
    speed_dead_time: npt.NDArray[np.float64]
    speed_lag: npt.NDArray[np.float64]
    accel_max: npt.NDArray[np.float64]
    speed_gain: npt.NDArray[np.float64]
    speed_trim_time: npt.NDArray[np.float64]
    yaw_dead_time: npt.NDArray[np.float64]
    yaw_lag: npt.NDArray[np.float64]
    yaw_accel_max: npt.NDArray[np.float64]
    yaw_gain: npt.NDArray[np.float64]
    yaw_full_speed: npt.NDArray[np.float64]
    turn_radius_min: npt.NDArray[np.float64]
    speed_max: npt.NDArray[np.float64]
    yaw_rate_max: npt.NDArray[np.float64]
    heading_offset: npt.NDArray[np.float64]
    pose_delay: npt.NDArray[np.float64]
    pose_rate: npt.NDArray[np.float64]
    internal_step: npt.NDArray[np.float64]

    def __init__(self, responses: Sequence[Response]) -> None:
        for key in _RESPONSE_KEYS:
            setattr(self, key, np.array([getattr(r, key) for r in responses], dtype=float))


class _PoseNoise:
    """The runs' measurement noise on x, y (m) and theta (rad): one draw per step, shape (3, N).

    Both batch plants draw it alike (the generator is untouched when no run has noise).
    """

    def __init__(self, options: dict[str, np.ndarray], rng: np.random.Generator) -> None:
        self.std = np.stack([options["noise_position_std"], options["noise_position_std"],
                             options["noise_heading_std"]])  # fmt: skip
        self.noisy = bool(np.any(self.std > 0.0))
        self.rng = rng
        self.values = np.zeros_like(self.std)
        self.sample()

    def sample(self) -> None:
        if self.noisy:
            self.values = self.rng.standard_normal(self.std.shape) * self.std


def _whole_steps(seconds: npt.NDArray[np.float64], h: float, what: str) -> npt.NDArray[np.int64]:
    """``seconds`` (shape (N,)) as whole numbers of steps h; a ValueError naming ``what`` otherwise."""
    steps = np.rint(seconds / h)
    if np.any(np.abs(steps * h - seconds) > 1e-9 * h):
        bad = float(seconds[np.argmax(np.abs(steps * h - seconds))])
        raise ValueError(
            f"{what} {bad!r} s is not a whole number of {h!r} s steps: the batch simulator keeps "
            "poses and commands on the grid only (use the per-run simulation, or a step that divides it)"
        )
    return steps.astype(np.int64)


def _pose_rows(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows x (m), y (m), theta (rad) of poses of shape (3, N)."""
    x, y, theta = poses
    return x, y, theta


class BatchRover:
    """N :class:`~agvfmu.core.response.RoverModel` vehicles on one grid t_k = t0 + k h, over arrays.

    The model's equations, step for step: a setpoint given at t_k acts on speed (times
    ``speed_gain``) after ``speed_dead_time`` and on the yaw channel after ``yaw_dead_time``
    (:func:`~agvfmu.core.plant.follow_dead_time` over the two channels' queues, the earlier
    channel promoted first, as the model does); each channel follows its target through
    :func:`~agvfmu.core.response.setpoint_response` on the internal grid; the pose moves along the
    exact arc of each sub-step's mean speed and delivered yaw rate
    (:func:`~agvfmu.core.response.delivered_yaw_rate`). The pose at every grid point of the
    last ``history`` steps is kept for :meth:`pose_back`.
    """

    def __init__(
        self,
        responses: Sequence[Response],
        pose0: np.ndarray,
        v0: np.ndarray,
        omega0: np.ndarray,
        t0: float,
        h: float,
        history: int,
    ) -> None:
        r = self.response = _ResponseArrays(responses)
        self.n = len(responses)
        self.t0, self.h = t0, h
        self.x, self.y, self.theta = (pose0[:, i].copy() for i in range(3))
        self.pose0 = pose0.copy()
        self.v, self.w = np.array(v0, dtype=float), np.array(omega0, dtype=float)
        self.initial = np.stack([self.v / r.speed_gain, self.w])  # the speed asked, the yaw channel
        self.targets = self.initial.copy()
        self.trim = np.zeros(self.n)  # the speed channel's trim (Response.speed_trim_time), m/s
        self.limited = (self.v.copy(), self.w.copy())  # each channel's rate-limited setpoint
        self.some_trim = bool(np.any(r.speed_trim_time > 0.0))
        self.dead = np.stack([r.speed_dead_time, r.yaw_dead_time])
        self.ring_size = int(np.max(np.ceil(self.dead / h))) + 3
        self.ring = np.zeros((2, self.ring_size, self.n))
        self.active = np.full((2, self.n), -1, dtype=np.int64)
        self._given = -1
        self._due: np.ndarray | None = None
        self.columns = np.arange(self.n)
        self.lags = (r.speed_lag, r.yaw_lag)
        self.accels = (r.accel_max, r.yaw_accel_max)
        self.some = tuple(
            (bool(np.any(a > 0.0)), bool(np.any(b > 0.0)))
            for a, b in zip(self.lags, self.accels, strict=True)
        )
        self.dynamics = np.any(np.stack([*self.lags, *self.accels]) > 0.0, axis=0)
        self.car_like = bool(np.any(r.yaw_full_speed > 0.0) or np.any(r.turn_radius_min > 0.0))
        self.history = history + 1
        self.poses = np.zeros((3, self.history, self.n))
        self.poses[:, 0] = self.x, self.y, self.theta
        self.k = 0
        self.first: tuple[np.ndarray, np.ndarray] | None = None  # the first sub-step's velocity

    @property
    def pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.x, self.y, self.theta

    @property
    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Speed (m/s) and yaw rate delivered (rad/s) now."""
        return self.v, self._deliver(self.w, self.v)

    def _deliver(self, channel: np.ndarray, speed: np.ndarray) -> np.ndarray:
        if not self.car_like and np.all(self.response.yaw_gain == 1.0):
            return channel
        delivered: np.ndarray = delivered_yaw_rate(
            channel,
            speed,
            self.response,
            np.abs,
            np.minimum,
            np.copysign,
            np.where,
            np.any,
        )
        return delivered

    def step(self, k: int, v: np.ndarray, omega: np.ndarray) -> None:
        """Give the setpoints (m/s, rad/s, shape (N,)) at t_k and advance to t_k + h."""
        t = self.t0 + k * self.h
        slot = k % self.ring_size
        v, omega = clip_setpoint(v, omega, self.response, np.minimum, np.maximum, np.where)
        self.ring[0, slot] = v
        self.ring[1, slot] = omega
        self._given, self._due = k, None
        follow_dead_time(
            t, t + self.h, self.h, self._next_due, self._promote, self._advance, np.any, np.minimum, np.where
        )
        self.k = k + 1
        self.poses[:, self.k % self.history] = self.x, self.y, self.theta

    def pose_back(
        self, k: int, steps: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose at grid point k - steps (shape (N,)); before the start, the model's pose
        extended back from its first sub-step to the time ``tau`` (s), as RoverModel.pose_at does."""
        index = k - steps
        stored = self.poses[:, np.maximum(index, 0) % self.history, self.columns]
        if np.all(index >= 0):
            return _pose_rows(stored)
        if k == 0 or self.first is None:  # nothing moved yet: the model's pose
            return _pose_rows(np.where(index >= 0, stored, self.pose0.T))
        v, omega = self.first
        dt = tau - self.t0
        x0, y0, theta0 = self.pose0.T
        dx, dy = arc_displacement(theta0, v * dt, omega * dt)
        back = np.stack([x0 + dx, y0 + dy, theta0 + omega * dt])
        return _pose_rows(np.where(index >= 0, stored, back))

    def _next_due(self) -> np.ndarray:
        if self._due is None:
            following = self.active + 1
            self._due = np.where(following <= self._given, (self.t0 + following * self.h) + self.dead, np.inf)
        due: npt.NDArray[np.float64] = np.minimum(self._due[0], self._due[1])  # the earlier channel's, s
        return due

    def _promote(self, due: np.ndarray) -> None:
        assert self._due is not None
        speed_first = self._due[0] <= self._due[1]
        self.active[0] += due & speed_first
        self.active[1] += due & ~speed_first
        self._due = None
        slot = self.active % self.ring_size
        for c in (0, 1):
            self.targets[c] = np.where(
                self.active[c] >= 0, self.ring[c, slot[c], self.columns], self.initial[c]
            )

    def _advance(self, dt: np.ndarray, mask: np.ndarray | None) -> None:
        if mask is not None and bool(np.all(mask)):
            mask = None
        r = self.response
        substeps = np.where(self.dynamics, np.maximum(1.0, np.ceil(dt / r.internal_step - 1e-9)), 1.0)
        if mask is not None:
            substeps = np.where(mask, substeps, 0.0)
        sub = dt / np.maximum(substeps, 1.0)
        every_run = int(np.min(substeps))
        v, w, trim = self.v, self.w, self.trim
        lv, lw = self.limited
        asked = self.targets[0]
        (speed_lag, yaw_lag), (speed_accel, yaw_accel) = self.lags, self.accels
        (some_speed_lag, some_yaw_lag), (some_speed_accel, some_yaw_accel) = zip(*self.some, strict=True)
        for i in range(int(np.max(substeps))):
            acting = None if i < every_run else substeps > i
            lv_new, v_new, v_mean = setpoint_response(
                lv, v, r.speed_gain * asked + trim, sub, speed_lag, speed_accel, np.exp, np.copysign,
                np.where, some_speed_lag, some_speed_accel,
            )  # fmt: skip
            if self.some_trim:
                trimmed = speed_trim(trim, asked, v_mean, sub, r, np.where)
                trim = trimmed if acting is None else np.where(acting, trimmed, trim)
            lw_new, w_new, w_mean = setpoint_response(
                lw, w, self.targets[1], sub, yaw_lag, yaw_accel, np.exp, np.copysign, np.where,
                some_yaw_lag, some_yaw_accel,
            )  # fmt: skip
            self._move(v_mean, self._deliver(w_mean, v_mean), sub, acting)
            if acting is None:
                v, w, lv, lw = v_new, w_new, lv_new, lw_new
            else:
                v, w = np.where(acting, v_new, v), np.where(acting, w_new, w)
                lv, lw = np.where(acting, lv_new, lv), np.where(acting, lw_new, lw)
        self.v, self.w, self.trim, self.limited = v, w, trim, (lv, lw)

    def _move(self, v: np.ndarray, omega: np.ndarray, dt: np.ndarray, mask: np.ndarray | None) -> None:
        if self.first is None:
            self.first = (np.broadcast_to(v, (self.n,)).copy(), np.broadcast_to(omega, (self.n,)).copy())
        dx, dy = arc_displacement(self.theta, v * dt, omega * dt)
        turn = omega * dt
        if mask is not None:
            dx, dy, turn = np.where(mask, dx, 0.0), np.where(mask, dy, 0.0), np.where(mask, turn, 0.0)
        self.x = self.x + dx
        self.y = self.y + dy
        self.theta = self.theta + turn


class BatchRoverPlant:
    """N vehicles answering with their responses: :class:`~agvfmu.sim.rover.RoverPlant` on arrays.

    The wheel commands, clipped to ``wheel_speed_max``, give the body setpoint of their
    :func:`~agvfmu.core.kinematics.body_velocity`; the pose reported at t_k is the pose at
    t_k - ``pose_delay`` (a whole number of steps), plus the plant's noise.
    """

    def __init__(self, runs: BatchRuns, t0: float, h: float, rng: np.random.Generator) -> None:
        assert runs.responses is not None
        o = runs.options
        self.n = runs.size
        self.vehicle = BatchVehicle(
            runs.plant_geometry[:, 0], runs.plant_geometry[:, 1], o["wheel_speed_max"]
        )
        self.limit = o["wheel_speed_max"]
        self.pose_delay = np.array([r.pose_delay for r in runs.responses])
        self.delay_steps = _whole_steps(self.pose_delay, h, "pose_delay")
        self.h = h
        self.rover = BatchRover(
            runs.responses, runs.pose0, o["v0"], o["omega0"], t0, h, int(np.max(self.delay_steps)) + 1
        )
        self.noise = _PoseNoise(o, rng)
        offset = np.array([r.heading_offset for r in runs.responses])
        self.offset = offset if np.any(offset != 0.0) else None

    def measured(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose that arrives at t_k (the pose pose_delay earlier, with noise), m, m, rad."""
        rover = self.rover
        tau = (rover.t0 + k * self.h) - self.pose_delay
        x, y, theta = rover.pose_back(k, self.delay_steps, tau) if np.any(self.delay_steps) else rover.pose
        if self.offset is not None:
            theta = theta + self.offset
        if not self.noise.noisy:
            return x, y, theta
        return x + self.noise.values[0], y + self.noise.values[1], theta + self.noise.values[2]

    @property
    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        return self.rover.velocity

    def step(self, k: int, omega_left: np.ndarray, omega_right: np.ndarray) -> None:
        """Advance from t_k to t_k + h with the wheel commands (rad/s, shape (N,)) given at t_k."""
        limit = self.limit
        if np.any(limit > 0.0):
            bound = np.where(limit > 0.0, limit, np.inf)
            omega_left = np.clip(omega_left, -bound, bound)
            omega_right = np.clip(omega_right, -bound, bound)
        v, omega = body_velocity(omega_left, omega_right, self.vehicle)
        self.rover.step(k, v, omega)
        self.noise.sample()


class BatchPrediction:
    """The tracker's delay prediction for N runs: :class:`~agvfmu.sim.rover.TrackerPrediction` over arrays.

    Run i's predictor model is ``runs.predictor_responses()[i]`` with its channels aligned
    (:class:`~agvfmu.core.response.ChannelAlignment`: the quicker channel held back to the
    slower one's dead time, :attr:`holds` steps of it per channel); its lead model (the dead
    time taken out, :meth:`~agvfmu.core.response.Response.lead_model`) is a :class:`BatchRover`
    from the origin, fed with the applied commands. The prediction at t_k is the measured pose
    followed by the lead model's motion from t_k - horizon to t_k. :meth:`applied` returns what
    the plant is sent: the alignment's delay line is a ring of past body commands, the held
    channel read ``holds`` steps back (the initial velocity before the first is old enough).
    Before that, a run's command is mapped through its vehicle's delivery as
    :meth:`~agvfmu.sim.rover.TrackerPrediction.applied` maps it (the same equations, the mapped
    yaw rate bounded by the response's ``yaw_rate_max``), and the lead model is fed the mapped
    command. Runs without ``predict`` see the
    measured pose (and ``lead`` 0) and are sent their own commands, unmapped.
    """

    def __init__(self, runs: BatchRuns, t0: float, h: float) -> None:
        assert runs.predict is not None
        self.on = runs.predict.astype(bool)
        o = runs.options
        alignments = [ChannelAlignment(r) for r in runs.predictor_responses()]
        responses = [a.response for a in alignments]
        leads, models = zip(*(r.lead_model() for r in responses), strict=True)
        self.lead = np.where(self.on, np.array(leads, dtype=float), 0.0)
        self.pose_delay = np.array([r.pose_delay for r in responses])
        self.horizon = np.array([r.prediction_horizon for r in responses])
        self.steps = _whole_steps(np.where(self.on, self.horizon, 0.0), h, "the prediction horizon")
        held = np.array([a.holds for a in alignments], dtype=float).T  # (2, N): speed, yaw
        self.holds = np.stack(
            [_whole_steps(np.where(self.on, held[c], 0.0), h, "the channel alignment's hold") for c in (0, 1)]
        )
        self.shifted = np.any(self.holds > 0, axis=0)
        self.delivery = _ResponseArrays(responses)
        d = self.delivery
        self.mapped = self.on & ((d.yaw_full_speed > 0.0) | (d.turn_radius_min > 0.0)
                                 | (d.speed_gain != 1.0) | (d.yaw_gain != 1.0)
                                 | (d.speed_lag > 0.0) | (d.yaw_lag > 0.0))  # fmt: skip
        self.sends = self.shifted | self.mapped  # runs not sent their input as it is
        self.ring_size = int(np.max(self.holds)) + 1
        self.commands = np.zeros((2, self.ring_size, runs.size))
        self.initial = np.stack([o["v0"], o["omega0"]])
        self.columns = np.arange(runs.size)
        self.h, self.t0 = h, t0
        self.vehicle = runs.tracker
        origin = np.zeros((runs.size, 3))
        self.model = BatchRover(models, origin, o["v0"], o["omega0"], t0, h, int(np.max(self.steps)) + 1)

    def predict(
        self, k: int, measured: tuple[np.ndarray, np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose at t_k + lead from the pose that arrived at t_k."""
        model = self.model
        tau = ((self.t0 + k * self.h) - self.pose_delay) - self.lead
        then = model.pose_back(k, self.steps, tau)
        motion = relative_pose(then, model.pose, np.cos, np.sin)
        predicted = compose_pose(measured, motion, np.cos, np.sin)
        x, y, theta = (np.where(self.on, p, m) for p, m in zip(predicted, measured, strict=True))
        return x, y, theta

    def applied(
        self, k: int, omega_left: np.ndarray, omega_right: np.ndarray, reference: ReferenceSample
    ) -> tuple[np.ndarray, np.ndarray]:
        """The wheel speeds (rad/s) the trackers applied at t_k in; the wheel speeds to send out.

        Their body setpoints are mapped through each vehicle's delivery (at the lead model's
        speed now, the speed at t_k + lead, and the reference speed ``v_ref``, m/s, shape (N,)
        or a scalar) and the lead model is given the mapped setpoints; a run whose channels are
        aligned or whose command is mapped is sent the (aligned) setpoint as wheel speeds of
        its tracker's geometry, the others their input.
        """
        v, omega = body_velocity(omega_left, omega_right, self.vehicle)
        if np.any(self.mapped):
            v_ask, omega_ask = command_equations(
                self.delivery, v, omega, self.model.v, np.asarray(reference.v, dtype=float),
                self.delivery.yaw_rate_max, 0.1,
                np.abs, np.minimum, np.maximum, np.copysign, np.where, np.any,
                np.asarray(reference.dv, dtype=float), np.asarray(reference.domega, dtype=float),
            )  # fmt: skip
            v, omega = np.where(self.mapped, v_ask, v), np.where(self.mapped, omega_ask, omega)
        self.model.step(k, v, omega)
        if not np.any(self.sends):
            return omega_left, omega_right
        if not np.any(self.shifted):
            left, right = wheel_speeds(v, omega, self.vehicle)
            return np.where(self.sends, left, omega_left), np.where(self.sends, right, omega_right)
        self.commands[:, k % self.ring_size] = v, omega
        back = k - self.holds  # (2, N): the step whose command each channel sends now
        stored = self.commands[np.arange(2)[:, None], np.maximum(back, 0) % self.ring_size, self.columns]
        sent = np.where(back >= 0, stored, self.initial)
        left, right = wheel_speeds(sent[0], sent[1], self.vehicle)
        return np.where(self.sends, left, omega_left), np.where(self.sends, right, omega_right)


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
    pinned_time : numpy.ndarray
        The longest unbroken time the command was held at a limit, s: the tracker's wheel-speed
        limit, or the vehicle's speed or yaw-rate cap (``Response.speed_max``, ``yaw_rate_max``:
        the command is then scaled to it as the gateway scales it). The gateway stops a run
        whose commands stay at their limits longer than its ``--pinned-time``.
    final_x_e, final_y_e, final_theta_e : numpy.ndarray
        Errors at the last communication point.
    diverged : numpy.ndarray of bool
    trajectories : numpy.ndarray or None
        Shape (N, n + 1, len(COLUMNS)) when kept: run i's rows as :class:`SimulationResult`.
    saturated : numpy.ndarray or None
        Shape (N, n + 1), the tracker's saturation flags, when trajectories are kept.
    iae_late : numpy.ndarray
        Integral of the position error hypot(x_e, y_e) from ``late_after`` on (m s,
        trapezoidal over the communication points from the first at or after it; zeros when
        the run ends before it).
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
    pinned_time: np.ndarray
    final_x_e: np.ndarray
    final_y_e: np.ndarray
    final_theta_e: np.ndarray
    diverged: np.ndarray
    trajectories: np.ndarray | None = None
    saturated: np.ndarray | None = None
    iae_late: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(self.diverged.shape[0])

    @property
    def settling(self) -> np.ndarray:
        """Time after which all three errors stay in their band, s."""
        settling: npt.NDArray[np.float64] = np.maximum(
            np.maximum(self.settling_x, self.settling_y), self.settling_theta
        )
        return settling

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


def _caps(runs: BatchRuns) -> tuple[np.ndarray, np.ndarray] | None:
    """The vehicles' speed and yaw-rate caps (m/s, rad/s, 0 = none), None when no run has one."""
    if runs.responses is None:
        return None
    speed = np.array([r.speed_max for r in runs.responses])
    yaw = np.array([r.yaw_rate_max for r in runs.responses])
    return (speed, yaw) if np.any(speed > 0.0) or np.any(yaw > 0.0) else None


def simulate_batch(
    runs: BatchRuns,
    step: float,
    stop_time: float,
    keep_trajectories: bool = False,
    noise_seed: int | None = None,
    late_after: float = math.inf,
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
    late_after : float
        Start of :attr:`BatchResult.iae_late`'s integral, s.
    """
    h = float(step)
    n = step_count(stop_time, h)
    size = runs.size
    seed = noise_seed if noise_seed is not None else [int(s) for s in runs.options["noise_seed"]]
    rng = np.random.default_rng(seed)
    plant = BatchPlant(runs, 0.0, h, rng) if runs.responses is None else BatchRoverPlant(runs, 0.0, h, rng)
    prediction = BatchPrediction(runs, 0.0, h) if runs.predict is not None and np.any(runs.predict) else None
    lead = None if prediction is None else prediction.lead
    reference = _ReferenceTable(runs.references, runs.reference_index)
    gains = BatchGains(*(runs.gains[:, i].copy() for i in range(4)))
    vehicle = runs.tracker
    time = 0.0 + np.arange(n + 1) * h
    band = (SETTLING_TOLERANCE["x_e"], SETTLING_TOLERANCE["y_e"], SETTLING_TOLERANCE["theta_e"])
    last_outside = np.full((3, size), -1, dtype=np.int64)
    iae = np.zeros((3, size))
    effort = np.zeros(size)
    iae_late = np.zeros(size)
    late_start = int(np.searchsorted(time, late_after - 1e-9 * h)) if math.isfinite(late_after) else n + 1
    peak_v, peak_omega, peak_wheel = np.zeros(size), np.zeros(size), np.zeros(size)
    saturated_steps = np.zeros(size)
    pinned_steps = np.zeros(size, dtype=np.int64)
    longest_pinned = np.zeros(size, dtype=np.int64)
    caps = _caps(runs)
    diverged = np.zeros(size, dtype=bool)
    rows = np.empty((size, n + 1, len(COLUMNS))) if keep_trajectories else None
    flags = np.empty((size, n + 1), dtype=bool) if keep_trajectories else None
    with np.errstate(all="ignore"):
        for k in range(n + 1):
            t = 0.0 + k * h
            ref = reference.sample_at(t, lead)
            x, y, theta = measured = plant.measured(k)
            seen = measured if prediction is None else prediction.predict(k, measured)
            out = track(ref, *seen, gains, vehicle)
            errors = np.stack(np.broadcast_arrays(out.x_e, out.y_e, out.theta_e))
            outside = ~(np.abs(errors) <= np.asarray(band)[:, None])
            last_outside = np.where(outside, k, last_outside)
            ref_left, ref_right = wheel_speeds(ref.v, ref.omega, vehicle)
            abs_errors = np.abs(errors)
            deviation = (out.omega_left - ref_left) ** 2 + (out.omega_right - ref_right) ** 2
            weight = 0.5 * h if k in (0, n) else h
            iae += weight * abs_errors
            if k >= late_start:
                late_weight = 0.5 * h if k in (late_start, n) else h
                iae_late += late_weight * np.hypot(errors[0], errors[1])
            effort += weight * deviation
            peak_v = np.fmax(peak_v, np.abs(out.v_cmd))
            peak_omega = np.fmax(peak_omega, np.abs(out.omega_cmd))
            peak_wheel = np.fmax(peak_wheel, np.maximum(np.abs(out.omega_left), np.abs(out.omega_right)))
            if rows is not None and flags is not None:
                v, omega = plant.velocity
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
                at_limits = np.asarray(out.saturated, dtype=bool)
                if caps is not None:
                    v_law, omega_law = body_velocity(left, right, vehicle)
                    v_cap, omega_cap, limited = limit_command(
                        v_law, omega_law, caps[0], caps[1], np.abs, np.minimum, np.where
                    )
                    left, right = wheel_speeds(v_cap, omega_cap, vehicle)
                    at_limits = at_limits | limited
                pinned_steps = np.where(at_limits & ~diverged, pinned_steps + 1, 0)
                longest_pinned = np.maximum(longest_pinned, pinned_steps)
                if prediction is not None:
                    left, right = prediction.applied(k, left, right, ref)
                    left, right = np.where(diverged, 0.0, left), np.where(diverged, 0.0, right)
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
        pinned_time=longest_pinned * h,
        final_x_e=final[0].copy(),
        final_y_e=final[1].copy(),
        final_theta_e=final[2].copy(),
        diverged=diverged,
        trajectories=rows,
        saturated=flags,
        iae_late=iae_late,
    )
