"""Gain tuning: search k1..k4 for a scenario family with the batch simulator, serially or on Dask.

The family is the scenario itself plus ``family_size - 1`` copies whose initial pose is
perturbed (uniformly, by up to ``position_spread`` in x and y and ``heading_spread`` in theta,
drawn from the seed), all with the scenario's reference and plant, so the plant's vehicle-
response options (dead time, lag, acceleration limit, motor limit) are part of what is tuned
for. The tracker's wheel-speed limit is the tuning's ``wheel_limit`` in every run.

The search is :func:`scipy.optimize.differential_evolution` over log10(k1..k4) within
:data:`LOG10_BOUNDS`, seeded, with the scenario's gains placed in the first population, and
with ``vectorized=True``: each generation's whole population is one call, whose runs
(candidates x family) are cut into fixed batches of ``batch_size`` runs for
:func:`agvfmu.batch.simulate_batch`. The batches go to a Dask cluster (or are run in order
in-process) and come back in order, and their composition does not depend on how many
workers there are, so a seed gives the same result on one worker and on many.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.batch import BatchResult, BatchRuns, simulate_batch
from ..sim.scenarios import Scenario

__all__ = [
    "LOG10_BOUNDS",
    "DEFAULT_WHEEL_LIMIT",
    "TuningOptions",
    "GainReport",
    "TuningResult",
    "family_poses",
    "run_costs",
    "evaluate_gains",
    "tune",
    "scenario_toml",
    "write_outputs",
]

LOG10_BOUNDS = ((-1.0, 1.3), (-1.0, 1.3), (-1.0, 2.0), (-1.0, 1.7))
"""Search box of log10(k1), log10(k2), log10(k3), log10(k4): k1, k2 in [0.1, 20], k3 in
[0.1, 100], k4 in [0.1, 50]."""

DEFAULT_WHEEL_LIMIT = 20.0
"""Wheel-speed limit (rad/s) used when neither the options nor the scenario give one."""

GAIN_NAMES = ("k1", "k2", "k3", "k4")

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
        Cost of a run that diverged.
    seed : int
        Seeds the family and the search.
    batch_size : int
        Runs per batch handed to the batch simulator (and to one Dask task).
    stop_time, step : float or None
        The runs' time grid, s (default: the scenario's).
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
    seed: int = 0
    batch_size: int = 256
    stop_time: float | None = None
    step: float | None = None

    def __post_init__(self) -> None:
        for name in ("budget", "population_per_gain", "family_size", "batch_size"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(
                    f"TuningOptions.{name} must be a whole number >= 1, got {getattr(self, name)!r}"
                )
        for name in (
            "position_spread",
            "heading_spread",
            "effort_weight",
            "saturation_weight",
            "saturation_cost",
            "diverged_cost",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TuningOptions.{name} must be finite and >= 0, got {value!r}")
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
    + saturation_weight * saturation_time (+ saturation_cost if saturation_time > 0)``

    IAE is the integral of the absolute error over the run (m s, m s, rad s: one radian
    counts as one metre); ``effort`` the integral of the squared deviation of the applied
    wheel speeds from the reference's own wheel speeds ((rad/s)^2 s, see
    :class:`agvfmu.batch.BatchResult`); ``saturation_time`` the time the tracker's
    wheel-speed limit scaled the command (s). The limit is thus never exceeded (the tracker
    scales the wheels), and reaching it at all costs a fixed ``saturation_cost`` on top,
    which makes the limit in effect a constraint. A run that diverged, or whose cost is not
    finite, costs ``diverged_cost``.
    """
    cost = (
        result.iae_x
        + result.iae_y
        + result.iae_theta
        + options.effort_weight * result.effort
        + options.saturation_weight * result.saturation_time
        + np.where(result.saturation_time > 0.0, options.saturation_cost, 0.0)
    )
    bad = result.diverged | ~np.isfinite(cost)
    return np.where(bad, options.diverged_cost, np.minimum(cost, options.diverged_cost))


def _tuning_runs(scenario: Scenario, gains: np.ndarray, poses: np.ndarray, limit: float) -> BatchRuns:
    runs = BatchRuns.like(scenario, gains=gains, pose0=poses)
    tracker = runs.tracker._replace(wheel_speed_max=np.full(runs.size, limit))
    return dataclasses.replace(runs, tracker=tracker)


def _evaluate_batch(
    scenario: Scenario, gains: np.ndarray, poses: np.ndarray, options: TuningOptions
) -> np.ndarray:
    """Costs of one batch of runs: row i has gains[i] from poses[i]. Runs on a Dask worker."""
    runs = _tuning_runs(scenario, gains, poses, options.limit_for(scenario))
    result = simulate_batch(runs, _step(scenario, options), _stop(scenario, options))
    return run_costs(result, options)


def _step(scenario: Scenario, options: TuningOptions) -> float:
    return scenario.step if options.step is None else options.step


def _stop(scenario: Scenario, options: TuningOptions) -> float:
    return scenario.stop_time if options.stop_time is None else options.stop_time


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
) -> np.ndarray:
    """Family cost (mean run cost) of each gain set, gains shape (S, 4) -> costs shape (S,)."""
    gains = np.atleast_2d(np.asarray(gains, dtype=float))
    poses = family_poses(scenario, options)
    family = poses.shape[0]
    all_gains = np.repeat(gains, family, axis=0)
    all_poses = np.tile(poses, (gains.shape[0], 1))
    size = options.batch_size
    batches = [
        (scenario, all_gains[i : i + size], all_poses[i : i + size], options)
        for i in range(0, all_gains.shape[0], size)
    ]

    def done(i: int) -> None:
        if progress is not None:
            progress(batches[i][1].shape[0] / family)

    costs = np.concatenate(mapper(_evaluate_batch, batches, done))
    return costs.reshape(gains.shape[0], family).mean(axis=1)


@dataclass(frozen=True)
class GainReport:
    """One gain set on the family: its cost and what the paper's table compares."""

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

    @property
    def within_limit(self) -> bool:
        return self.saturation_time == 0.0 and self.diverged == 0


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

    @property
    def improvement(self) -> float:
        """Relative cost reduction of the tuned gains against the scenario's, 0..1."""
        return 1.0 - self.tuned.cost / self.baseline.cost

    def tuned_scenario(self) -> Scenario:
        """The scenario with the tuned gains and the tuning's wheel-speed limit."""
        k1, k2, k3, k4 = self.tuned.gains
        tuned = self.scenario.replace(
            tracker={"k1": k1, "k2": k2, "k3": k3, "k4": k4, "wheel_speed_max": self.wheel_limit}
        )
        return dataclasses.replace(tuned, name=f"{self.scenario.name}-tuned")


def gain_report(scenario: Scenario, gains: Sequence[float], options: TuningOptions) -> GainReport:
    """Simulate the family with one gain set and summarise it."""
    poses = family_poses(scenario, options)
    runs = _tuning_runs(
        scenario, np.tile(np.asarray(gains, float), (poses.shape[0], 1)), poses, options.limit_for(scenario)
    )
    result = simulate_batch(runs, _step(scenario, options), _stop(scenario, options))
    costs = run_costs(result, options)
    tracking = result.iae_x + result.iae_y + result.iae_theta + options.effort_weight * result.effort
    # the same family with the scenario's own tracker limit (0 = none) instead of the tuning's
    own = float(scenario.tracker["wheel_speed_max"])
    unlimited = simulate_batch(
        dataclasses.replace(runs, tracker=runs.tracker._replace(wheel_speed_max=np.full(runs.size, own))),
        _step(scenario, options),
        _stop(scenario, options),
    )
    return GainReport(
        gains=tuple(float(g) for g in gains),  # type: ignore[arg-type]
        cost=float(costs.mean()),
        run_costs=tuple(float(c) for c in costs),
        settling_x=float(result.settling_x[0]),
        settling_y=float(result.settling_y[0]),
        settling_theta=float(result.settling_theta[0]),
        worst_settling=float(np.max(result.settling)),
        peak_wheel=float(np.max(result.peak_wheel)),
        saturation_time=float(np.max(result.saturation_time)),
        diverged=int(np.count_nonzero(result.diverged)),
        iae=float(np.mean(result.iae_x + result.iae_y + result.iae_theta)),
        effort=float(np.mean(result.effort)),
        tracking_cost=float(np.mean(np.where(result.diverged, np.inf, tracking))),
        diverged_without_limit=int(np.count_nonzero(unlimited.diverged)),
    )


def tune(
    scenario: Scenario,
    options: TuningOptions | None = None,
    client: Any = None,
    progress: Callable[[float], None] | None = None,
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
        return evaluate_gains(scenario, gains, options, mapper, progress)

    def record(intermediate_result: Any) -> None:  # scipy passes it by this name
        history.append(float(intermediate_result.fun))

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
    tuned = gain_report(scenario, 10.0**found.x, options)
    baseline = gain_report(scenario, start, options)
    return TuningResult(scenario, options, limit, tuned, baseline, tuple(history), evaluations)


# -- outputs ----------------------------------------------------------------------------------


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return json.dumps(str(value))


def scenario_toml(scenario: Scenario, comment: str = "") -> str:
    """A scenario as a complete TOML file in the format of ``models/*.toml`` (angles in rad)."""
    from ..sim.scenarios import _SECTIONS

    geometry = ("wheel_radius", "track_width")
    lines = [f"# {line}".rstrip() for line in comment.splitlines()]
    lines += [f"name = {_toml_value(scenario.name)}"]
    if scenario.title:
        lines.append(f"title = {_toml_value(scenario.title)}")
    if scenario.paper_claim:
        lines.append(f"paper_claim = {_toml_value(scenario.paper_claim)}")
    tables: dict[str, dict[str, Any]] = {
        "experiment": {"stop_time": float(scenario.stop_time), "step": float(scenario.step)},
        "reference": dict(scenario.reference),
        "vehicle": {k: scenario.tracker[k] for k in geometry},
        "tracker": {k: scenario.tracker[k] for k in _SECTIONS["tracker"]},
        "plant": {k: scenario.plant[k] for k in _SECTIONS["plant"]},
    }
    for section, values in tables.items():
        lines += ["", f"[{section}]"]
        lines += [f"{key} = {_toml_value(value)}" for key, value in values.items()]
    return "\n".join(lines) + "\n"


_HEADER = (
    "| gains | k1, k2, k3, k4 | cost | mean IAE | mean effort "
    "| settling x_e / y_e / theta_e (nominal run) | worst settling (family) | peak wheel (rad/s) "
    "| saturated (worst run) | diverged |\n|---|---|---|---|---|---|---|---|---|---|"
)


def _seconds(value: float) -> str:
    return "never" if math.isinf(value) else f"{value:.2f} s"


def report_markdown(result: TuningResult, files: dict[str, str]) -> str:
    """The tuning report: cost definition, tuned against the scenario's gains, the figure."""
    o = result.options
    tuned, base = result.tuned, result.baseline
    name = result.scenario.name

    def row(label: str, g: GainReport) -> str:
        gains = ", ".join(f"{v:.4g}" for v in g.gains)
        return (
            f"| {label} | {gains} | {g.cost:.4f} | {g.iae:.4f} | {g.effort:.2f} "
            f"| {_seconds(g.settling_x)} / {_seconds(g.settling_y)} / {_seconds(g.settling_theta)} "
            f"| {_seconds(g.worst_settling)} | {g.peak_wheel:.2f} | {g.saturation_time:.2f} s "
            f"| {g.diverged} of {len(g.run_costs)} |"
        )

    lower = base.cost - tuned.cost
    verdict = (
        f"The tuned gains cost {tuned.cost:.4f} against {base.cost:.4f} for the scenario's gains: "
        f"{lower:.4f} lower ({100.0 * result.improvement:.1f} %)."
        if lower > 0.0
        else f"The search found nothing better than the scenario's gains (cost {base.cost:.4f})."
    )
    limit = (
        "The tuned gains stay within the wheel-speed limit on every run of the family "
        f"(peak {tuned.peak_wheel:.2f} rad/s, never saturated)."
        if tuned.within_limit
        else f"The tuned gains reach the wheel-speed limit for up to {tuned.saturation_time:.2f} s."
    )
    r = result.scenario.reference
    p = result.scenario.plant
    return f"""# Gain tuning: {name}

{verdict}
{limit}

{_HEADER}
{row("scenario's (paper's)", base)}
{row("tuned", tuned)}

Without the limit terms (mean of IAE + {o.effort_weight:g} * effort) the costs are {base.tracking_cost:.4f}
(scenario's gains) and {tuned.tracking_cost:.4f} (tuned). With the scenario's own tracker limit
(`wheel_speed_max = {result.scenario.tracker["wheel_speed_max"]}`, 0 = none) in place of
{result.wheel_limit} rad/s, {base.diverged_without_limit} of {len(base.run_costs)} runs diverge with the
scenario's gains and {tuned.diverged_without_limit} of {len(tuned.run_costs)} with the tuned gains.

![{name} tuning]({files["plot"]})

Tuned scenario: `{files["toml"]}` (run it with `agvfmu simulate {files["toml"]}`; its `[tracker]`
table is what the FMUs and the gateway take).

## What was tuned for

- Reference: `route = {r.get("route", "")!r}`, v_ref0 = {r["v_ref0"]} m/s,
  omega_ref0 = {r["omega_ref0"]} rad/s.
- Plant: dead time {p["dead_time"]} s, wheel lag {p["wheel_lag"]} s, wheel acceleration limit
  {p["wheel_accel_max"]} rad/s^2 (0 = none), motor limit {p["wheel_speed_max"]} rad/s (0 = none).
- Family: the scenario's initial pose and {o.family_size - 1} more, perturbed uniformly by up to
  {o.position_spread} m in x and y and {o.heading_spread} rad in theta (seed {o.seed}).
- Tracker wheel-speed limit: {result.wheel_limit} rad/s in every run.
- Runs of {_stop(result.scenario, o)} s at h = {_step(result.scenario, o)} s.

## Cost

Per run, `J = IAE(x_e) + IAE(y_e) + IAE(theta_e) + {o.effort_weight:g} * effort
+ {o.saturation_weight:g} * saturation_time (+ {o.saturation_cost:g} if saturation_time > 0)`:
integrals of the absolute errors (m s and rad s, one radian counted as one metre), the
integral of the squared deviation of the applied wheel speeds from the reference's own wheel
speeds ((rad/s)^2 s; the feed-forward is free), and the time during which the tracker's
wheel-speed limit had to scale the command (s). The limit itself is never exceeded (the
tracker scales both wheels); reaching it at all costs a fixed {o.saturation_cost:g} more, so in
effect the limit is a constraint. A diverged run costs {o.diverged_cost:g}.
A gain set's cost is the mean over the family.

## Search

scipy's differential evolution over log10(k1..k4) in {LOG10_BOUNDS}, seed {o.seed},
{o.population} candidates per generation, {len(result.history)} generations,
{result.evaluations} candidate evaluations ({result.evaluations * o.family_size} closed-loop runs),
the scenario's gains in the first population, batches of {o.batch_size} runs for the batch
simulator. Best cost by generation: {", ".join(f"{c:.4f}" for c in result.history)}.
"""


def plot_tuning(result: TuningResult, path: Path) -> Path:
    """Figure: nominal run with the scenario's and the tuned gains (path, errors, wheels), search."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenario, o = result.scenario, result.options
    limit = result.wheel_limit
    runs = []
    for report in (result.baseline, result.tuned):
        batch = _tuning_runs(scenario, np.array([report.gains]), family_poses(scenario, o)[:1], limit)
        runs.append(
            simulate_batch(batch, _step(scenario, o), _stop(scenario, o), keep_trajectories=True).run(0)
        )
    labels = ("scenario's gains", "tuned gains")
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    ax = axes[0, 0]
    ax.plot(runs[0]["x_ref"], runs[0]["y_ref"], "k--", lw=1, label="reference")
    for run, label in zip(runs, labels, strict=True):
        finite = np.isfinite(run["x"]) & (np.abs(run["x"]) < 1e3) & (np.abs(run["y"]) < 1e3)
        ax.plot(run["x"][finite], run["y"][finite], label=label)
    ax.set(xlabel="x (m)", ylabel="y (m)", title="path (nominal run)", aspect="equal")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    for run, label, color in zip(runs, labels, ("C0", "C1"), strict=True):
        ax.plot(
            run["time"], np.hypot(run["x_e"], run["y_e"]), color=color, label=f"{label}: |(x_e, y_e)| (m)"
        )
        ax.plot(run["time"], np.abs(run["theta_e"]), ":", color=color, label=f"{label}: |theta_e| (rad)")
    ax.set(xlabel="t (s)", yscale="log", title="errors", ylim=(1e-6, 1e2))
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    for run, label in zip(runs, labels, strict=True):
        ax.plot(run["time"], np.maximum(np.abs(run["omega_left"]), np.abs(run["omega_right"])), label=label)
    ax.axhline(limit, color="r", lw=1, ls="--", label="limit")
    ax.set(xlabel="t (s)", ylabel="rad/s", title="largest wheel speed", ylim=(0, 1.2 * limit))
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    ax.plot(np.arange(1, len(result.history) + 1), result.history, "o-")
    ax.axhline(result.baseline.cost, color="k", ls="--", lw=1, label="scenario's gains")
    ax.set(xlabel="generation", ylabel="best family cost", title="search", yscale="log")
    ax.legend(fontsize=8)
    fig.suptitle(f"{scenario.name}: tuned k = {', '.join(f'{g:.3g}' for g in result.tuned.gains)}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_outputs(result: TuningResult, out_dir: Path) -> dict[str, Path]:
    """Write ``SCENARIO-tuned.toml``, ``SCENARIO-tuning.md`` and ``SCENARIO-tuning.png``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = result.scenario.name
    paths = {
        "toml": out_dir / f"{name}-tuned.toml",
        "report": out_dir / f"{name}-tuning.md",
        "plot": out_dir / f"{name}-tuning.png",
    }
    comment = (
        f"{name} with gains tuned by 'agvfmu tune' (see {paths['report'].name}).\n"
        f"Family cost {result.tuned.cost:.6g} against {result.baseline.cost:.6g} with the scenario's gains."
    )
    paths["toml"].write_text(scenario_toml(result.tuned_scenario(), comment), encoding="utf-8")
    plot_tuning(result, paths["plot"])
    files = {"plot": paths["plot"].name, "toml": str(paths["toml"])}
    paths["report"].write_text(report_markdown(result, files), encoding="utf-8")
    return paths
