"""Gain tuning, the search: k1..k4 for a scenario family with the batch simulator, serially or on Dask.

The family is the scenario itself plus ``family_size - 1`` copies whose initial pose is
perturbed (uniformly, by up to ``position_spread`` in x and y and ``heading_spread`` in theta,
drawn from the seed), all with the scenario's reference and plant, so the plant's vehicle-
response options (dead time, lag, acceleration limit, motor limit) are part of what is tuned
for. The tracker's wheel-speed limit is the tuning's ``wheel_limit`` in every run.

A tuning scenario may also list a family of vehicle responses (``[[family]]``, see
:mod:`agvfmu.sim.scenarios`): each candidate is then costed over responses x poses (every
member from every start), and each diverged run adds ``diverged_cost`` to the family cost on
top of the mean, so a divergence in any member dominates it. ``predict`` tunes the loop with
the tracker's delay prediction (each member's response as the predictor's model), the loop
that will run on the vehicle.

Further scenarios (*legs*, :func:`tuning_legs`) can join the family: each candidate is then
also costed from each leg's own start (and its perturbed copies), on its own reference and
time grid, with the first scenario's responses, limits and prediction, and the family cost is
the mean over every run of every leg. Gains for a vehicle that runs several trajectories (the
gateway's defaults: the warehouse route at 0.5 m/s and the paper's circle at 0.2 m/s, where
the law's lateral stiffness, which scales with the reference speed, is much lower) are tuned
on all of them at once.

The search is :func:`scipy.optimize.differential_evolution` over log10(k1..k4) within
:data:`LOG10_BOUNDS`, seeded, with the scenario's gains placed in the first population, and
with ``vectorized=True``: each generation's whole population is one call, whose runs
(candidates x family) are cut into fixed batches of ``batch_size`` runs for
:func:`agvfmu.sim.batch.simulate_batch`. The batches go to a Dask cluster (or are run in order
in-process) and come back in order, and their composition does not depend on how many
workers there are, so a seed gives the same result on one worker and on many.

The search minimises the cost of :func:`run_costs`, whose limit terms dominate it when the
scenario's gains reach the wheel-speed limit. Because the scenario's gains seed the search
(clipped to :data:`LOG10_BOUNDS`), the tuned gains never cost more than them on that cost, by
construction: it is no measure of the tuning. :class:`GainReport` therefore keeps
the tracking part (:func:`tracking_costs`) and the penalty apart, and
:mod:`agvfmu.tools.tuning.report` compares the two gain sets on each.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...core import Response
from ...sim.batch import BatchResult, BatchRuns, simulate_batch
from ...sim.scenarios import Scenario
from ...sim.simulation import SimulationResult

__all__ = [
    "LOG10_BOUNDS",
    "DEFAULT_WHEEL_LIMIT",
    "TuningOptions",
    "GainReport",
    "TuningResult",
    "family_poses",
    "family_members",
    "member_models",
    "MISMATCH",
    "tuning_legs",
    "family_cost",
    "MemberErrors",
    "run_costs",
    "stopped",
    "evaluate_gains",
    "tracking_costs",
    "simulate_family",
    "nominal_run",
    "gain_report",
    "serial_mapper",
    "dask_mapper",
    "tune",
]

LOG10_BOUNDS = ((-2.0, 1.3), (-1.0, 1.3), (-1.0, 2.0), (-1.0, 1.7))
"""Search box of log10(k1), log10(k2), log10(k3), log10(k4): k1 in [0.01, 20], k2 in [0.1, 20],
k3 in [0.1, 100], k4 in [0.1, 50]. k1 (1/s, the along-track error's rate) reaches further down
than the others, so that a search that ends at 0.1 is not the box's edge."""

DEFAULT_WHEEL_LIMIT = 20.0
"""Wheel-speed limit (rad/s) used when neither the options nor the scenario give one."""

GAIN_NAMES = ("k1", "k2", "k3", "k4")

_WHOLE = ("budget", "population_per_gain", "family_size", "batch_size")
_NON_NEGATIVE = (
    "position_spread",
    "heading_spread",
    "effort_weight",
    "saturation_weight",
    "saturation_cost",
    "diverged_cost",
    "convergence_weight",
)

Mapper = Callable[[Callable[..., Any], Sequence[tuple[Any, ...]], Callable[[int], None]], list[Any]]
"""``mapper(function, argument_tuples, done)``: the results of ``function(*args)`` in order;
``done(i)`` is called as batch i finishes."""


@dataclass(frozen=True)
class TuningOptions:
    """What to tune for and how hard to search.

    Attributes
    ----------
    budget : int
        Number of candidate gain sets to evaluate (each over the whole family), about; the
        search runs ``ceil(budget / population) `` generations of ``population`` candidates.
    population_per_gain : int
        Candidates per generation per gain (differential evolution's ``popsize``): the
        population is 4 times this.
    family_size : int
        Runs per candidate: the scenario and ``family_size - 1`` perturbed initial poses.
    position_spread, heading_spread : float
        Largest perturbation of the initial x, y (m) and theta (rad).
    wheel_limit : float or None
        The tracker's wheel-speed limit in every run, rad/s. None: the scenario's tracker
        ``wheel_speed_max`` when it is set, else :data:`DEFAULT_WHEEL_LIMIT`.
    effort_weight : float
        Weight of the control effort in the cost, 1 / ((rad/s)^2).
    saturation_weight : float
        Cost per second during which the limit had to scale the command, 1/s.
    saturation_cost : float
        Cost of a run that reached the limit at all (on top of the weighted time), so that
        any gain set that stays clear of the limit beats one that reaches it.
    diverged_cost : float
        Cost of a run that diverged, or that the gateway would have stopped because its
        commands stayed at their limits for longer than ``pinned_time``.
    pinned_time : float
        The gateway's ``--pinned-time``, s: a run whose command stays at a limit (the tracker's
        wheel-speed limit, or the vehicle's speed or yaw-rate cap, ``Response.speed_max`` and
        ``yaw_rate_max``) for longer is stopped there, and costs ``diverged_cost`` (inf: none).
    seed : int
        Seeds the family and the search.
    batch_size : int
        Runs per batch handed to the batch simulator (and to one Dask task).
    stop_time, step : float or None
        The runs' time grid, s (default: the scenario's).
    predict : bool or None
        Tune with the tracker's delay prediction on (None: the scenario's ``predict``).
    converged_after : float
        The per-member errors of the report are measured from this time on, s; so is the
        convergence term of the cost.
    mismatch : bool
        Tuning one measured vehicle with prediction (a response, no ``[[family]]``): its family
        also holds the vehicle as it may differ from what was measured, the tracker's model the
        measured one (:data:`MISMATCH`: what ArduPilot Rover SITL's estimator does to the pose
        the tracker sees), so the gains do not rest on a perfect model.
    convergence_weight : float
        Weight of the convergence term of the cost, 1/(m s): the integral of the position
        error from ``converged_after`` on (m s), so that an error that is still there then
        (slow convergence from a start offset, a steady error) costs more than its share of
        the whole run's IAE.
    """

    budget: int = 640
    population_per_gain: int = 8
    family_size: int = 8
    position_spread: float = 0.1
    heading_spread: float = 0.2
    wheel_limit: float | None = None
    effort_weight: float = 1e-3
    saturation_weight: float = 100.0
    saturation_cost: float = 100.0
    diverged_cost: float = 1e3
    pinned_time: float = 1.0
    seed: int = 0
    batch_size: int = 256
    stop_time: float | None = None
    step: float | None = None
    predict: bool | None = None
    converged_after: float = 10.0
    convergence_weight: float = 0.0
    mismatch: bool = True

    def __post_init__(self) -> None:
        checks = (
            (_WHOLE, lambda v: int(v) == v and v >= 1, "a whole number >= 1"),
            (_NON_NEGATIVE, lambda v: math.isfinite(v) and v >= 0.0, "finite and >= 0"),
        )
        for names, valid, wanted in checks:
            for name in names:
                value = getattr(self, name)
                if not valid(value):
                    raise ValueError(f"TuningOptions.{name} must be {wanted}, got {value!r}")
        if not self.pinned_time > 0.0:
            raise ValueError(f"TuningOptions.pinned_time must be > 0 s, got {self.pinned_time!r}")
        if self.wheel_limit is not None and not (math.isfinite(self.wheel_limit) and self.wheel_limit > 0.0):
            raise ValueError(f"TuningOptions.wheel_limit must be > 0 rad/s, got {self.wheel_limit!r}")

    @property
    def population(self) -> int:
        return 4 * self.population_per_gain

    def limit_for(self, scenario: Scenario) -> float:
        """The wheel-speed limit (rad/s) the family's tracker uses."""
        if self.wheel_limit is not None:
            return float(self.wheel_limit)
        own = float(scenario.tracker["wheel_speed_max"])
        return own if own > 0.0 else DEFAULT_WHEEL_LIMIT

    def step_for(self, scenario: Scenario) -> float:
        """The runs' communication step, s."""
        return scenario.step if self.step is None else self.step

    def stop_for(self, scenario: Scenario) -> float:
        """The runs' stop time, s."""
        return scenario.stop_time if self.stop_time is None else self.stop_time

    def predict_for(self, scenario: Scenario) -> bool:
        """Whether the runs' tracker predicts over the delay."""
        return scenario.predict if self.predict is None else self.predict


MISMATCH = (
    ("delivering 5 % more speed", {"speed_gain": 1.05}),
    ("delivering 5 % less speed", {"speed_gain": 0.95}),
    ("its heading 1.7 deg off (left)", {"heading_offset": 0.03}),
    ("its heading 1.7 deg off (right)", {"heading_offset": -0.03}),
)
"""How a measured vehicle may differ from its vehicle file while the tracker's model stays the file's:
the vehicle's speed by 5 % (ArduPilot's EKF velocity carries a bias of 1-3 cm/s along the heading,
which its speed controller drives out, so the pose moves up to 6 % faster or slower than asked at
0.5 m/s, changing from segment to segment), its reported heading by 0.03 rad (SITL's EKF yaw steps
by about 2 degrees when the vehicle starts to move and settles over minutes). Speed factors multiply
the gain."""


def _mismatched(scenario: Scenario, options: TuningOptions | None) -> bool:
    return (
        options is not None and options.mismatch and not scenario.family
        and scenario.response is not None and options.predict_for(scenario)
    )  # fmt: skip


def family_members(
    scenario: Scenario, options: TuningOptions | None = None
) -> tuple[tuple[str, Response | None], ...]:
    """The vehicle responses of the family by name: the ``[[family]]`` list, else the scenario's own
    (and with ``options`` that ask for it, the scenario's own as :data:`MISMATCH` changes it)."""
    if scenario.family:
        return tuple((m.name, m.response) for m in scenario.family)
    own = ((scenario.name, scenario.response),)
    if not _mismatched(scenario, options):
        return own
    r = scenario.response
    assert r is not None
    variants = []
    for label, change in MISMATCH:
        values = {k: (getattr(r, k) * v if k == "speed_gain" else v) for k, v in change.items()}
        variants.append((f"{scenario.name}, {label}", dataclasses.replace(r, **values)))
    return own + tuple(variants)


def member_models(scenario: Scenario, options: TuningOptions | None = None) -> tuple[Response | None, ...]:
    """The tracker's model of each member of :func:`family_members` (None: the member's response)."""
    members = family_members(scenario, options)
    if not _mismatched(scenario, options):
        return (None,) * len(members)
    return (scenario.response,) * len(members)


def tuning_legs(scenario: Scenario, others: Sequence[Scenario]) -> tuple[Scenario, ...]:
    """The scenario and each of ``others`` as a leg of its tuning family.

    A leg keeps its own name, reference, start (``x0``, ``y0``, ``theta0``, ``v0``,
    ``omega0``) and time grid, and takes the first scenario's vehicle: its response and
    ``[[family]]`` members, its tracker's and motors' wheel-speed limits, and its prediction.
    """
    legs = [scenario]
    for other in others:
        leg = other.replace(
            tracker={"wheel_speed_max": scenario.tracker["wheel_speed_max"]},
            plant={k: scenario.plant[k] for k in ("wheel_speed_max", "wheel_radius", "track_width")},
        )
        legs.append(
            dataclasses.replace(
                leg, response=scenario.response, family=scenario.family, predict=scenario.predict
            )
        )
    return tuple(legs)


def _family_runs(scenario: Scenario, options: TuningOptions) -> tuple[np.ndarray, list[Response | None]]:
    """Each run of one candidate: member-major, the poses of :func:`family_poses` for each member."""
    poses = family_poses(scenario, options)
    members = family_members(scenario, options)
    responses = [response for _, response in members for _ in range(poses.shape[0])]
    return np.tile(poses, (len(members), 1)), responses


def _family_models(scenario: Scenario, options: TuningOptions) -> list[Response | None]:
    """The tracker's model in each run of :func:`_family_runs`."""
    count = family_poses(scenario, options).shape[0]
    return [model for model in member_models(scenario, options) for _ in range(count)]


def family_cost(costs: np.ndarray, diverged: np.ndarray, options: TuningOptions, scenario: Scenario) -> float:
    """A candidate's family cost: the mean run cost, plus ``diverged_cost`` per diverged run
    when the scenario lists a response family (so any member's divergence dominates)."""
    several = bool(scenario.family) or _mismatched(scenario, options)
    extra = options.diverged_cost * int(np.count_nonzero(diverged)) if several else 0.0
    return float(np.mean(costs)) + extra


def family_poses(scenario: Scenario, options: TuningOptions) -> np.ndarray:
    """Initial poses of the family, shape (family_size, 3): the scenario's first, then perturbed."""
    rng = np.random.default_rng([options.seed, 1])
    start = np.array([float(scenario.plant[k]) for k in ("x0", "y0", "theta0")])
    spread = np.array([options.position_spread, options.position_spread, options.heading_spread])
    offsets = rng.uniform(-1.0, 1.0, (options.family_size, 3)) * spread
    offsets[0] = 0.0
    return start + offsets


def run_costs(result: BatchResult, options: TuningOptions) -> np.ndarray:
    """The cost of each run (the quantity tuning minimises, averaged over the family).

    ``J = IAE(x_e) + IAE(y_e) + IAE(theta_e) + effort_weight * effort
    + convergence_weight * IAE(hypot(x_e, y_e), from converged_after on)
    + saturation_weight * saturation_time (+ saturation_cost if saturation_time > 0)``

    IAE is the integral of the absolute error over the run (m s, m s, rad s: one radian
    counts as one metre); ``effort`` the integral of the squared deviation of the applied
    wheel speeds from the reference's own wheel speeds ((rad/s)^2 s, see
    :class:`agvfmu.sim.batch.BatchResult`); ``saturation_time`` the time the tracker's
    wheel-speed limit scaled the command (s). The limit is thus never exceeded (the tracker
    scales the wheels), and reaching it at all costs a fixed ``saturation_cost`` on top,
    which makes the limit in effect a constraint. A run that diverged, that the gateway would
    have stopped (:func:`stopped`), or whose cost is not finite, costs ``diverged_cost``.
    """
    cost = (
        tracking_costs(result, options)
        + options.saturation_weight * result.saturation_time
        + np.where(result.saturation_time > 0.0, options.saturation_cost, 0.0)
    )
    bad = stopped(result, options) | ~np.isfinite(cost)
    return np.where(bad, options.diverged_cost, np.minimum(cost, options.diverged_cost))


def stopped(result: BatchResult, options: TuningOptions) -> np.ndarray:
    """The runs that did not finish: diverged, or stopped by the gateway's pinned-commands rule
    (commands held at their limits for longer than ``options.pinned_time``)."""
    return np.asarray(result.diverged | (result.pinned_time > options.pinned_time), dtype=bool)


def tracking_costs(result: BatchResult, options: TuningOptions) -> np.ndarray:
    """The tracking part of each run's cost, without the limit terms: ``IAE(x_e) + IAE(y_e) +
    IAE(theta_e) + effort_weight * effort + convergence_weight * late IAE`` (m s, one radian
    counted as one metre); inf for a run that diverged."""
    tracking = result.iae_x + result.iae_y + result.iae_theta + options.effort_weight * result.effort
    if options.convergence_weight > 0.0:
        if result.iae_late is None:
            raise ValueError("the convergence term needs the batch's late IAE (simulate_family)")
        tracking = tracking + options.convergence_weight * result.iae_late
    return np.where(result.diverged, np.inf, tracking)


def simulate_family(
    scenario: Scenario,
    gains: np.ndarray,
    poses: np.ndarray,
    options: TuningOptions,
    limit: float | None = None,
    keep_trajectories: bool = False,
    responses: Sequence[Response | None] | None = None,
    models: Sequence[Response | None] | None = None,
) -> BatchResult:
    """Runs of the scenario: run i with gains[i] (shape (N, 4)) from poses[i] (shape (N, 3)).

    The tracker's wheel-speed limit is ``limit`` (rad/s, 0 = none) in every run, by default
    the tuning's (:meth:`TuningOptions.limit_for`); the time grid is the options'. Run i's
    vehicle is ``responses[i]`` (all None: the scenario's plant; default: the scenario's), its
    tracker's model of it ``models[i]`` (None: the vehicle's response).
    """
    given = None if responses is None or all(r is None for r in responses) else list(responses)
    if given is not None and any(r is None for r in given):
        raise ValueError("a family's members must all have a response or none")
    runs = BatchRuns.like(
        scenario,
        gains=gains,
        pose0=poses,
        responses=given,
        predict=options.predict_for(scenario),  # type: ignore[arg-type]
        models=_models(given, models),
    )
    wheel_limit = options.limit_for(scenario) if limit is None else limit
    tracker = runs.tracker._replace(wheel_speed_max=np.full(runs.size, wheel_limit))
    return simulate_batch(
        dataclasses.replace(runs, tracker=tracker),
        options.step_for(scenario),
        options.stop_for(scenario),
        keep_trajectories=keep_trajectories,
        late_after=options.converged_after,
    )


def _models(
    responses: Sequence[Response] | None, models: Sequence[Response | None] | None
) -> list[Response] | None:
    if responses is None or models is None or all(m is None for m in models):
        return None
    return [r if m is None else m for r, m in zip(responses, models, strict=True)]


def nominal_run(scenario: Scenario, gains: Sequence[float], options: TuningOptions) -> SimulationResult:
    """The scenario's own start with one gain set and the tuning's limit, with its rows."""
    start = family_poses(scenario, options)[:1]
    gain_rows = np.array([gains], dtype=float)
    first = [family_members(scenario, options)[0][1]]
    return simulate_family(scenario, gain_rows, start, options, keep_trajectories=True, responses=first).run(
        0
    )


def _evaluate_batch(
    scenario: Scenario,
    gains: np.ndarray,
    poses: np.ndarray,
    options: TuningOptions,
    responses: Sequence[Response | None] | None = None,
    models: Sequence[Response | None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Costs and divergence flags of one batch of runs: row i has gains[i] from poses[i] with
    responses[i] (its tracker's model models[i]). Runs on a Dask worker."""
    result = simulate_family(scenario, gains, poses, options, responses=responses, models=models)
    return run_costs(result, options), stopped(result, options)


def serial_mapper(
    function: Callable[..., Any], arguments: Sequence[tuple[Any, ...]], done: Callable[[int], None]
) -> list[Any]:
    """Run the batches one after the other, in this process."""
    results = []
    for i, args in enumerate(arguments):
        results.append(function(*args))
        done(i)
    return results


def dask_mapper(client: Any) -> Mapper:
    """A mapper that sends each batch to the Dask cluster of ``client`` and gathers in order."""
    from distributed import as_completed

    def mapper(
        function: Callable[..., Any], arguments: Sequence[tuple[Any, ...]], done: Callable[[int], None]
    ) -> list[Any]:
        futures = [client.submit(function, *args, pure=False) for args in arguments]
        index = {future.key: i for i, future in enumerate(futures)}
        for future in as_completed(futures):
            done(index[future.key])
        return [future.result() for future in futures]

    return mapper


def evaluate_gains(
    scenario: Scenario,
    gains: np.ndarray,
    options: TuningOptions,
    mapper: Mapper = serial_mapper,
    progress: Callable[[float], None] | None = None,
    legs: Sequence[Scenario] = (),
) -> np.ndarray:
    """Family cost (mean run cost) of each gain set, gains shape (S, 4) -> costs shape (S,).

    ``legs`` are further scenarios of the family (from :func:`tuning_legs`, the scenario
    itself excluded): their runs join the mean.
    """
    gains = np.atleast_2d(np.asarray(gains, dtype=float))
    size = options.batch_size
    batches: list[tuple[Any, ...]] = []
    spans = []  # per leg: its first batch, its number of batches, its runs per candidate
    for leg in (scenario, *legs):
        poses, responses = _family_runs(leg, options)
        family = poses.shape[0]
        all_gains = np.repeat(gains, family, axis=0)
        all_poses = np.tile(poses, (gains.shape[0], 1))
        all_responses = responses * gains.shape[0]
        all_models = _family_models(leg, options) * gains.shape[0]
        first = len(batches)
        batches += [
            (leg, all_gains[i : i + size], all_poses[i : i + size], options, all_responses[i : i + size],
             all_models[i : i + size])
            for i in range(0, all_gains.shape[0], size)
        ]  # fmt: skip
        spans.append((first, len(batches) - first, family))
    runs_per_candidate = sum(family for _, _, family in spans)

    def done(i: int) -> None:
        if progress is not None:
            progress(batches[i][1].shape[0] / runs_per_candidate)

    parts = mapper(_evaluate_batch, batches, done)
    costs, diverged = [], []
    for first, count, family in spans:
        leg_parts = parts[first : first + count]
        costs.append(np.concatenate([c for c, _ in leg_parts]).reshape(gains.shape[0], family))
        diverged.append(np.concatenate([d for _, d in leg_parts]).reshape(gains.shape[0], family))
    return np.array(
        [
            family_cost(c, d, options, scenario)
            for c, d in zip(np.hstack(costs), np.hstack(diverged), strict=True)
        ]
    )


@dataclass(frozen=True)
class MemberErrors:
    """One family member with one gain set, from the scenario's start: errors after convergence.

    Attributes
    ----------
    name : str
    max_error, rms_error : float
        Largest and root-mean-square position error hypot(x_e, y_e) from
        ``converged_after`` on, m (inf when the run diverged).
    max_heading_error : float
        Largest |theta_e| from then on, rad.
    peak_wheel : float
        Largest applied wheel speed over the run, rad/s.
    peak_omega : float
        Largest |omega_cmd| the law asked for, rad/s.
    diverged : bool
    """

    name: str
    max_error: float
    rms_error: float
    max_heading_error: float
    peak_wheel: float
    peak_omega: float
    diverged: bool


def member_errors(
    scenario: Scenario, gains: Sequence[float], options: TuningOptions
) -> tuple[MemberErrors, ...]:
    """Each family member's errors after convergence with one gain set, from the scenario's start."""
    members = family_members(scenario, options)
    start = family_poses(scenario, options)[:1]
    rows = np.tile(np.asarray(gains, dtype=float), (len(members), 1))
    result = simulate_family(
        scenario, rows, np.tile(start, (len(members), 1)), options, keep_trajectories=True,
        responses=[r for _, r in members], models=member_models(scenario, options),
    )  # fmt: skip
    found = []
    for i, (name, _) in enumerate(members):
        run = result.run(i)
        after = run["time"] >= min(options.converged_after, float(run["time"][-1]))
        error = np.hypot(run["x_e"][after], run["y_e"][after])
        diverged = bool(result.diverged[i])
        found.append(
            MemberErrors(
                name=name,
                max_error=math.inf if diverged else float(np.max(error)),
                rms_error=math.inf if diverged else float(np.sqrt(np.mean(error**2))),
                max_heading_error=math.inf if diverged else float(np.max(np.abs(run["theta_e"][after]))),
                peak_wheel=float(result.peak_wheel[i]),
                peak_omega=float(result.peak_omega[i]),
                diverged=diverged,
            )
        )
    return tuple(found)


@dataclass(frozen=True)
class GainReport:
    """One gain set on the family: its cost, split into tracking and penalty, and what the
    paper's table compares.

    Attributes
    ----------
    gains : tuple of float
        k1..k4.
    cost : float
        Family cost, the mean of :func:`run_costs` (what the search minimises).
    run_costs : tuple of float
        Each run's cost, the scenario's start first.
    settling_x, settling_y, settling_theta : float
        Settling times of the nominal run (the scenario's start), s; inf if never.
    worst_settling : float
        Largest settling time (all three errors) over the family, s.
    peak_wheel : float
        Largest applied wheel speed over the family, rad/s.
    saturation_time : float
        Longest time the tracker's limit scaled the command, over the family's runs, s.
    diverged : int
        Runs that diverged with the tuning's wheel-speed limit, or that the gateway's
        pinned-commands rule would have stopped (:func:`stopped`).
    iae : float
        Mean over the family of IAE(x_e) + IAE(y_e) + IAE(theta_e), m s.
    effort : float
        Mean control effort, (rad/s)^2 s.
    tracking_cost : float
        Mean of :func:`tracking_costs`: the cost without the limit terms; inf if a run diverged.
    diverged_without_limit : int
        Runs that diverge with the scenario's own tracker limit (0 = none) instead.
    pinned_time : float
        Longest unbroken time a run's command was held at a limit (the tracker's wheel-speed
        limit or the vehicle's speed or yaw-rate cap), over the family, s.
    pinned : int
        Runs the gateway's pinned-commands rule would have stopped (also counted in ``diverged``).
    members : tuple of MemberErrors
        Each vehicle response of the family from the scenario's start.
    """

    gains: tuple[float, float, float, float]
    cost: float
    run_costs: tuple[float, ...]
    settling_x: float
    settling_y: float
    settling_theta: float
    worst_settling: float
    peak_wheel: float
    saturation_time: float
    diverged: int
    iae: float
    effort: float
    tracking_cost: float
    diverged_without_limit: int
    members: tuple[MemberErrors, ...] = ()
    pinned_time: float = 0.0
    pinned: int = 0

    @property
    def within_limit(self) -> bool:
        """Never at a limit (the tracker's wheel speeds, the vehicle's caps) and never diverged."""
        return self.saturation_time == 0.0 and self.pinned_time == 0.0 and self.diverged == 0

    @property
    def penalty(self) -> float:
        """What the limit and divergence terms add to the tracking cost in :attr:`cost`
        (nan when the tracking cost is infinite)."""
        return self.cost - self.tracking_cost if math.isfinite(self.tracking_cost) else math.nan

    @property
    def settling(self) -> float:
        """Settling time of the nominal run, all three errors, s."""
        return max(self.settling_x, self.settling_y, self.settling_theta)


@dataclass(frozen=True)
class TuningResult:
    """What :func:`tune` found, with the scenario's own gains on the same family beside it."""

    scenario: Scenario
    options: TuningOptions
    wheel_limit: float
    tuned: GainReport
    baseline: GainReport
    history: tuple[float, ...] = field(default=())
    evaluations: int = 0
    legs: tuple[Scenario, ...] = ()
    """The family's further scenarios (:func:`tuning_legs`, the scenario itself excluded)."""

    @property
    def improvement(self) -> float:
        """Relative reduction of the family cost (penalty included) against the scenario's gains.

        Where the scenario's gains reach the limit this is almost all the penalty: see
        :attr:`tracking_change` and :mod:`agvfmu.tools.tuning.report` for the tracking alone.
        """
        return 1.0 - self.tuned.cost / self.baseline.cost

    @property
    def tracking_change(self) -> float:
        """Relative change of the tracking cost, tuned against the scenario's gains (> 0: worse)."""
        return self.tuned.tracking_cost / self.baseline.tracking_cost - 1.0

    def tuned_scenario(self) -> Scenario:
        """The scenario with the tuned gains and the tuning's wheel-speed limit."""
        k1, k2, k3, k4 = self.tuned.gains
        tuned = self.scenario.replace(
            tracker={"k1": k1, "k2": k2, "k3": k3, "k4": k4, "wheel_speed_max": self.wheel_limit}
        )
        return dataclasses.replace(
            tuned, name=f"{self.scenario.name}-tuned", predict=self.options.predict_for(self.scenario)
        )


def gain_report(
    scenario: Scenario, gains: Sequence[float], options: TuningOptions, legs: Sequence[Scenario] = ()
) -> GainReport:
    """Simulate the family (and its further ``legs``) with one gain set and summarise it."""
    results, unlimited = [], []
    for leg in (scenario, *legs):
        poses, responses = _family_runs(leg, options)
        models = _family_models(leg, options)
        rows = np.tile(np.asarray(gains, dtype=float), (poses.shape[0], 1))
        results.append(simulate_family(leg, rows, poses, options, responses=responses, models=models))
        # the same family with the scenario's own tracker limit (0 = none) instead of the tuning's
        own = float(leg.tracker["wheel_speed_max"])
        unlimited.append(
            simulate_family(leg, rows, poses, options, limit=own, responses=responses, models=models)
        )

    def joined(name: str) -> np.ndarray:
        return np.concatenate([getattr(r, name) for r in results])

    costs = np.concatenate([run_costs(r, options) for r in results])
    diverged = np.concatenate([stopped(r, options) for r in results])
    pinned = np.concatenate([stopped(r, options) & ~r.diverged for r in results])
    nominal = results[0]
    members = member_errors(scenario, gains, options)
    names = [name for name, _ in family_members(scenario, options)]
    for leg in legs:
        members += tuple(
            dataclasses.replace(found, name=f"{name} on {leg.name}")
            for found, name in zip(member_errors(leg, gains, options), names, strict=True)
        )
    return GainReport(
        gains=tuple(float(g) for g in gains),  # type: ignore[arg-type]
        cost=family_cost(costs, diverged, options, scenario),
        run_costs=tuple(float(c) for c in costs),
        settling_x=float(nominal.settling_x[0]),
        settling_y=float(nominal.settling_y[0]),
        settling_theta=float(nominal.settling_theta[0]),
        worst_settling=float(max(np.max(r.settling) for r in results)),
        peak_wheel=float(np.max(joined("peak_wheel"))),
        saturation_time=float(np.max(joined("saturation_time"))),
        diverged=int(np.count_nonzero(diverged)),
        iae=float(np.mean(joined("iae_x") + joined("iae_y") + joined("iae_theta"))),
        effort=float(np.mean(joined("effort"))),
        tracking_cost=float(np.mean(np.concatenate([tracking_costs(r, options) for r in results]))),
        diverged_without_limit=int(sum(np.count_nonzero(r.diverged) for r in unlimited)),
        members=members,
        pinned_time=float(np.max(joined("pinned_time"))),
        pinned=int(np.count_nonzero(pinned)),
    )


def tune(
    scenario: Scenario,
    options: TuningOptions | None = None,
    client: Any = None,
    progress: Callable[[float], None] | None = None,
    legs: Sequence[Scenario] = (),
) -> TuningResult:
    """Search k1..k4 minimising the family cost of :func:`run_costs` (mean over the family).

    Parameters
    ----------
    scenario : Scenario
        Reference, plant (with its vehicle-response options), initial pose and the gains to
        compare against (and to seed the search with).
    options : TuningOptions, optional
    client : distributed.Client, optional
        Run the batches on its cluster; None runs them in this process, in order.
    progress : callable, optional
        Called with the number of candidate evaluations each finished batch completes.
    legs : sequence of Scenario
        Further scenarios of the family, as :func:`tuning_legs` makes them (the scenario
        itself excluded).
    """
    from scipy.optimize import differential_evolution

    options = options or TuningOptions()
    mapper = dask_mapper(client) if client is not None else serial_mapper
    limit = options.limit_for(scenario)
    start = np.array([float(scenario.tracker[k]) for k in GAIN_NAMES])
    low, high = np.array(LOG10_BOUNDS).T
    x0 = np.clip(np.log10(start), low, high)
    generations = max(1, math.ceil(options.budget / options.population))
    history: list[float] = []
    evaluations = 0

    def cost(log_gains: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        gains = 10.0 ** np.atleast_2d(log_gains.T)
        evaluations += gains.shape[0]
        return evaluate_gains(scenario, gains, options, mapper, progress, legs)

    def record(intermediate_result: Any) -> None:  # scipy passes it by this name
        history.append(float(intermediate_result.fun))

    # the scenario's own gains first: a family the batch simulator cannot run fails here, with
    # its own message, not inside the search (which would wrap it in one of its own)
    baseline = gain_report(scenario, start, options, legs)
    found = differential_evolution(
        cost,
        LOG10_BOUNDS,
        popsize=options.population_per_gain,
        maxiter=generations - 1,
        tol=0.0,
        atol=0.0,
        rng=np.random.default_rng([options.seed, 2]),
        x0=x0,
        polish=False,
        vectorized=True,
        updating="deferred",
        callback=record,
    )
    tuned = gain_report(scenario, [float(g) for g in 10.0**found.x], options, legs)
    return TuningResult(scenario, options, limit, tuned, baseline, tuple(history), evaluations, tuple(legs))
