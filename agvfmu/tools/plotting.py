"""Figures as PNG files: the paper's panels for one run (path, pose errors, v and omega, wheels).

Drawn with matplotlib's object-oriented API (:class:`matplotlib.figure.Figure` on an Agg
canvas), so no backend is selected and no pyplot state is touched: importing this module, or
drawing, changes nothing process-wide.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..sim.simulation import SETTLING_TOLERANCE, SimulationResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["new_figure", "save_png", "plot_result"]


def new_figure(width: float, height: float, **options: Any) -> Figure:
    """A :class:`matplotlib.figure.Figure` of width x height inches on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), **options)
    FigureCanvasAgg(figure)
    return figure


def save_png(figure: Figure, path: Path, dpi: int) -> Path:
    """Write the figure as a PNG file (making its folder) and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    return path


def plot_result(result: SimulationResult, path: Path, title: str = "") -> Path:
    """Write a 2x2 figure (PNG) of a run and return its path.

    Panels: the path in the world frame with the reference; x_e, y_e, theta_e against time
    with the settling band; v and omega (commanded and reference) against time; the wheel
    speeds against time.
    """
    t = result["time"]
    fig = new_figure(12, 8.5, layout="constrained")
    axes = fig.subplots(2, 2)
    ax = axes[0, 0]
    ax.plot(result["x_ref"], result["y_ref"], "--", color="tab:gray", label="reference")
    ax.plot(result["x"], result["y"], color="tab:blue", label="AGV")
    ax.plot(result["x"][0], result["y"][0], "o", color="tab:blue", label="AGV start")
    ax.plot(result["x_ref"][0], result["y_ref"][0], "s", color="tab:gray", label="reference start")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="path", aspect="equal")
    ax.legend(loc="best", fontsize="small")

    ax = axes[0, 1]
    for column, label in (("x_e", "x_e [m]"), ("y_e", "y_e [m]"), ("theta_e", "θ_e [rad]")):
        ax.plot(t, result[column], label=label)
    band = SETTLING_TOLERANCE["x_e"]
    ax.axhspan(-band, band, color="tab:green", alpha=0.15, label=f"±{band} band")
    ax.set(xlabel="t [s]", ylabel="error", title="pose error (robot frame)")
    ax.legend(loc="best", fontsize="small")

    ax = axes[1, 0]
    ax.plot(t, result["v_cmd"], label="v [m/s]")
    ax.plot(t, result["omega_cmd"], label="ω [rad/s]")
    ax.plot(t, result["v_ref"], ":", color="tab:blue", label="v_r")
    ax.plot(t, result["omega_ref"], ":", color="tab:orange", label="ω_r")
    ax.set(xlabel="t [s]", title="commanded velocity")
    ax.legend(loc="best", fontsize="small")

    ax = axes[1, 1]
    ax.plot(t, result["omega_left"], label="ω_left")
    ax.plot(t, result["omega_right"], label="ω_right")
    ax.set(xlabel="t [s]", ylabel="[rad/s]", title="wheel speeds")
    ax.legend(loc="best", fontsize="small")

    for a in axes.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(title or result.scenario)
    return save_png(fig, path, dpi=110)
