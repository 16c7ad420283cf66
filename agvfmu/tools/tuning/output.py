"""Gain tuning, the output files: the tuned scenario (TOML), the report (Markdown), the figure (PNG)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w

from ...sim.scenarios import Scenario
from .report import report_markdown
from .search import TuningResult, nominal_run

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["scenario_toml", "search_points", "tuning_figure", "plot_tuning", "write_outputs"]

_GEOMETRY = ("wheel_radius", "track_width")


def scenario_toml(scenario: Scenario, comment: str = "") -> str:
    """A scenario as a complete TOML file in the format of ``models/*.toml`` (angles in rad).

    ``comment`` goes first, one ``#`` line per line. Written with ``tomli-w``, so
    :func:`agvfmu.sim.scenarios.load_scenario` reads back the same values.
    """
    document: dict[str, Any] = {"name": scenario.name}
    if scenario.title:
        document["title"] = scenario.title
    if scenario.paper_claim:
        document["paper_claim"] = scenario.paper_claim
    document.update(
        experiment={"stop_time": float(scenario.stop_time), "step": float(scenario.step)},
        reference=dict(scenario.reference),
        vehicle={k: scenario.tracker[k] for k in _GEOMETRY},
        tracker={k: v for k, v in scenario.tracker.items() if k not in _GEOMETRY},
        plant=dict(scenario.plant),
    )
    if scenario.predict:
        document["tracker"]["predict"] = True
    if scenario.response is not None:
        document["response"] = dataclasses.asdict(scenario.response)
    if scenario.family:
        document["family"] = [{"name": m.name, **dataclasses.asdict(m.response)} for m in scenario.family]
    header = "".join(f"# {line}".rstrip() + "\n" for line in comment.splitlines())
    return header + tomli_w.dumps(document)


def search_points(result: TuningResult) -> tuple[np.ndarray, np.ndarray]:
    """The search panel's points: generation (1, 2, ...) and the best family cost after it.

    scipy reports the best after each generation past the first (the seeded population); the
    tuned gains' cost stands for the last one, so a search of a single generation still has
    its point.
    """
    population = result.options.population
    generations = (
        max(1, -(-result.evaluations // population)) if result.evaluations else len(result.history) + 1
    )
    costs = list(result.history[: max(0, generations - 1)])
    points = np.arange(2, 2 + len(costs), dtype=float)
    if not costs or points[-1] < generations:
        costs.append(result.tuned.cost)
        points = np.append(points, float(generations))
    return points, np.asarray(costs, dtype=float)


def tuning_figure(result: TuningResult) -> Figure:
    """The figure of a tuning: each leg's nominal path, errors and wheels with both gain sets, and the search.

    One path panel per leg (the scenario, then each ``--also``), the errors and the largest wheel
    speed of every leg (colour: the gain set; line style: the leg) and the best family cost by
    generation, on whole-number generations, its axis holding every point and the scenario's cost.
    """
    from matplotlib.ticker import MaxNLocator

    from ..plotting import new_figure

    legs = (result.scenario, *result.legs)
    limit = result.wheel_limit
    labels, colors = ("scenario's gains", "tuned gains"), ("C0", "C1")
    styles = ("-", "--", "-.", ":")
    runs = [
        [nominal_run(leg, report.gains, result.options) for report in (result.baseline, result.tuned)]
        for leg in legs
    ]
    mosaic = [[f"path{i}" for i in range(len(legs))], ["errors", "wheels", "search"]]
    columns = max(3, len(legs))
    mosaic = [row + [row[-1]] * (columns - len(row)) for row in mosaic]
    fig = new_figure(11.0 if columns <= 3 else 3.7 * columns, 8.0, layout="constrained")  # 11 x 8 in
    axes = fig.subplot_mosaic(mosaic)
    for i, (leg, pair) in enumerate(zip(legs, runs, strict=True)):
        ax = axes[f"path{i}"]
        ax.plot(pair[0]["x_ref"], pair[0]["y_ref"], "k--", lw=1, label="reference")
        for run, label, color in zip(pair, labels, colors, strict=True):
            finite = np.isfinite(run["x"]) & (np.abs(run["x"]) < 1e3) & (np.abs(run["y"]) < 1e3)
            ax.plot(run["x"][finite], run["y"][finite], color=color, label=label)
        ax.set(xlabel="x (m)", ylabel="y (m)", title=f"path: {leg.name} (nominal start)", aspect="equal")
        ax.legend(fontsize=8)
    for i, (leg, pair) in enumerate(zip(legs, runs, strict=True)):
        style = styles[i % len(styles)]
        for run, label, color in zip(pair, labels, colors, strict=True):
            name = f"{leg.name}, {label}" if len(legs) > 1 else label
            position = np.hypot(run["x_e"], run["y_e"])
            axes["errors"].plot(run["time"], position, style, color=color, label=f"{name}: |(x_e, y_e)| (m)")
            wheels = np.maximum(np.abs(run["omega_left"]), np.abs(run["omega_right"]))
            axes["wheels"].plot(run["time"], wheels, style, color=color, label=name)
    axes["errors"].set(xlabel="t (s)", yscale="log", title="position error", ylim=(1e-6, 1e2))
    axes["errors"].legend(fontsize=7)
    axes["wheels"].axhline(limit, color="r", lw=1, ls="--", label=f"limit {limit:g} rad/s")
    axes["wheels"].set(xlabel="t (s)", ylabel="rad/s", title="largest wheel speed", ylim=(0, 1.2 * limit))
    axes["wheels"].legend(fontsize=7)
    ax = axes["search"]
    generation, cost = search_points(result)
    ax.plot(generation, cost, "o-", color="C1", label="best family cost (tuned)")
    ax.axhline(
        result.baseline.cost, color="k", ls="--", lw=1, label=f"scenario's gains: {result.baseline.cost:.4g}"
    )
    values = np.concatenate([cost, [result.baseline.cost]])
    values = values[np.isfinite(values) & (values > 0.0)]
    if values.size:
        low, high = float(values.min()), float(values.max())
        ax.set_ylim(low / 1.5, high * 1.5)  # every point inside, on the log axis
    ax.set_xlim(0.5, float(generation[-1]) + 0.5)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))  # one generation: one tick
    ax.set(xlabel="generation", ylabel="best family cost (with penalty)", title="search", yscale="log")
    ax.legend(fontsize=8)
    fig.suptitle(f"{result.scenario.name}: tuned k = {', '.join(f'{g:.3g}' for g in result.tuned.gains)}")
    return fig


def plot_tuning(result: TuningResult, path: Path) -> Path:
    """Write :func:`tuning_figure` as a PNG file and return its path."""
    from ..plotting import save_png

    return save_png(tuning_figure(result), path, dpi=100)


def _write_text(path: Path, text: str) -> None:
    """A file written whole or not at all (through ``NAME.part``)."""
    part = path.with_name(path.name + ".part")
    try:
        part.write_text(text, encoding="utf-8")
        part.replace(path)
    finally:
        part.unlink(missing_ok=True)


def write_outputs(result: TuningResult, out_dir: Path, figure: bool = True) -> dict[str, Path]:
    """Write ``SCENARIO-tuned.toml``, ``SCENARIO-tuning.md`` and ``SCENARIO-tuning.png``.

    Returns their paths by ``"toml"``, ``"report"`` and ``"plot"`` (no figure with
    ``figure=False``: matplotlib is an extra). Each file is written whole or not at all.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name, stem = result.scenario.name, result.scenario.slug  # files named after a safe stem only
    paths = {
        "toml": out_dir / f"{stem}-tuned.toml",
        "report": out_dir / f"{stem}-tuning.md",
        "plot": out_dir / f"{stem}-tuning.png",
    }
    t, b = result.tuned, result.baseline
    comment = (
        f"{name} with gains tuned by 'agvfmu tune' (see {paths['report'].name}).\n"
        f"Tracking cost {t.tracking_cost:.6g} against {b.tracking_cost:.6g} with the scenario's gains;\n"
        f"family cost with the limit penalty {t.cost:.6g} against {b.cost:.6g}."
    )
    _write_text(paths["toml"], scenario_toml(result.tuned_scenario(), comment))
    files = {"toml": str(paths["toml"])}
    if figure:
        plot_tuning(result, paths["plot"])
        files["plot"] = paths["plot"].name
    else:
        del paths["plot"]
    _write_text(paths["report"], report_markdown(result, files))
    return paths
