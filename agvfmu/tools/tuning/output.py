"""Gain tuning, the output files: the tuned scenario (TOML), the report (Markdown), the figure (PNG)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ...sim.scenarios import Scenario
from .report import report_markdown
from .search import TuningResult, nominal_run

__all__ = ["scenario_toml", "plot_tuning", "write_outputs"]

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


def plot_tuning(result: TuningResult, path: Path) -> Path:
    """Figure: nominal run with the scenario's and the tuned gains (path, errors, wheels), search."""
    from ..plotting import new_figure, save_png

    scenario, limit = result.scenario, result.wheel_limit
    runs = [nominal_run(scenario, report.gains, result.options) for report in (result.baseline, result.tuned)]
    labels = ("scenario's gains", "tuned gains")
    fig = new_figure(11, 8)
    axes = fig.subplots(2, 2)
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
    ax.set(xlabel="generation", ylabel="best family cost (with penalty)", title="search", yscale="log")
    ax.legend(fontsize=8)
    fig.suptitle(f"{scenario.name}: tuned k = {', '.join(f'{g:.3g}' for g in result.tuned.gains)}")
    fig.tight_layout()
    return save_png(fig, path, dpi=100)


def write_outputs(result: TuningResult, out_dir: Path) -> dict[str, Path]:
    """Write ``SCENARIO-tuned.toml``, ``SCENARIO-tuning.md`` and ``SCENARIO-tuning.png``.

    Returns their paths by ``"toml"``, ``"report"`` and ``"plot"``.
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
    paths["toml"].write_text(scenario_toml(result.tuned_scenario(), comment), encoding="utf-8")
    plot_tuning(result, paths["plot"])
    files = {"plot": paths["plot"].name, "toml": str(paths["toml"])}
    paths["report"].write_text(report_markdown(result, files), encoding="utf-8")
    return paths
