"""Figures as PNG files: one run's panels as an engineer reads them, from a result or a CSV.

The figure of a run (:func:`plot_result`) has six panels: the path (equal axes, the reference
and the AGV, start markers), the pose errors with the settling band and the settling times, the
same errors on a log scale, the forward speed v and the yaw rate omega (the reference, what the
law commanded, what was applied after the wheel-speed limit, the plant's actual; the limit drawn
and the intervals where it acted shaded) and the wheel speeds with their limit. The title
carries the scenario's name and title, its gains and the limit.

Every curve can be seen where it lies on another: what the law commanded is a wide pale band,
what was applied a line over it and the plant's actual a thin dotted line on top, so where the
limit does not act (applied = commanded) both still show. The settling times' labels are
stacked where they would overlap, and each legend lists only what is drawn inside its panel
(:func:`visible_legend`).

:func:`read_run_csv` reads back any CSV the tools write (a ``simulate`` CSV or a gateway
``--log`` CSV, told apart by the header) and :func:`plot_csv` draws its figure; that is the
``agvfmu plot`` command.

Drawn with matplotlib's object-oriented API (:class:`matplotlib.figure.Figure` on an Agg
canvas), so no backend is selected and no pyplot state is touched: importing this module, or
drawing, changes nothing process-wide.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core import Vehicle, body_velocity
from ..errors import AgvfmuError
from ..sim.simulation import COLUMNS, SETTLING_TOLERANCE, SimulationResult, divergence_bounds, read_csv

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..sim.scenarios import Scenario

__all__ = [
    "SIMULATE",
    "GATEWAY",
    "Stop",
    "Sent",
    "CsvRun",
    "new_figure",
    "save_png",
    "result_figure",
    "path_limits",
    "visible_legend",
    "settling_label_rows",
    "plot_result",
    "csv_kind",
    "read_run_csv",
    "plot_csv",
]

SIMULATE = "simulate"
""":func:`csv_kind` of a CSV ``agvfmu simulate`` wrote (header :data:`~agvfmu.sim.simulation.COLUMNS`)."""
GATEWAY = "gateway"
""":func:`csv_kind` of a gateway ``--log`` CSV (header :data:`~agvfmu.mavlink.flightlog.LOG_COLUMNS`)."""

SIZE = (12.0, 12.5)
"""The figure's size, inches (at :data:`DPI`, 1320 x 1375 pixels)."""
DPI = 110

_ERRORS = (("x_e", "x_e", "tab:blue"), ("y_e", "y_e", "tab:orange"), ("theta_e", "θ_e", "tab:green"))
_SATURATED_COLOR = "tab:red"
_LIMIT_STYLE: dict[str, Any] = {"color": "tab:red", "linestyle": (0, (6, 3)), "linewidth": 1.0}
# what the law commanded under what was applied under the plant's actual: wide, medium, thin on top
_COMMANDED_STYLE: dict[str, Any] = {"color": "tab:blue", "linewidth": 4.5, "alpha": 0.35, "zorder": 2.0}
_APPLIED_STYLE: dict[str, Any] = {"color": "tab:orange", "linewidth": 1.6, "zorder": 2.2}
_ACTUAL_STYLE: dict[str, Any] = {"color": "tab:green", "linewidth": 1.0, "linestyle": ":", "zorder": 2.4}


@dataclass(frozen=True)
class Stop:
    """A stop in a gateway log: tracking ended there (for a while or for good).

    Attributes
    ----------
    time : float
        Reference time of the last tracking row before the stop, s (the reference clock holds
        while stopped, so this is where the stop falls on the figure's time axis).
    x, y : float
        The vehicle's position in the stop's row, m (nan when it had none).
    reason : str
        The log's state, e.g. ``"stopped: pose stale"``.
    """

    time: float
    x: float
    y: float
    reason: str


@dataclass(frozen=True)
class Sent:
    """What the gateway sent on each tracking row: forward speed (m/s), yaw rate (rad/s, CCW)."""

    v: np.ndarray
    omega: np.ndarray


@dataclass(frozen=True)
class CsvRun:
    """A run read back from a CSV: the rows as a result, and what a gateway log adds.

    Attributes
    ----------
    path : Path
    kind : str
        :data:`SIMULATE` or :data:`GATEWAY`.
    result : SimulationResult
        The rows (for a gateway log, only its tracking rows), columns :data:`COLUMNS`.
    stops : tuple of Stop
        Where a gateway log stopped tracking (empty for a simulate CSV).
    sent : Sent or None
        The setpoints a gateway sent on the tracking rows (None for a simulate CSV).
    """

    path: Path
    kind: str
    result: SimulationResult
    stops: tuple[Stop, ...] = ()
    sent: Sent | None = None


@dataclass(frozen=True)
class _Limit:
    """The vehicle the wheel columns are converted with, and the wheel-speed limit to draw."""

    vehicle: Vehicle | None
    wheel_max: float
    """rad/s; 0 for no limit, nan when not known."""
    source: str
    """"" when from the scenario, else how it was found."""


def new_figure(width: float, height: float, **options: Any) -> Figure:
    """A :class:`matplotlib.figure.Figure` of width x height inches on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), **options)
    FigureCanvasAgg(figure)
    return figure


def save_png(figure: Figure, path: Path, dpi: int) -> Path:
    """Write the figure as a PNG file (making its folder) and return the path.

    Written to ``NAME.part`` and renamed, so an interrupted or failed write leaves no half file.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    try:
        figure.savefig(part, dpi=dpi, format="png")
        part.replace(path)
    finally:
        part.unlink(missing_ok=True)
    return path


# -- the figure of a run -----------------------------------------------------------------


def plot_result(
    result: SimulationResult,
    path: Path,
    title: str = "",
    *,
    scenario: Scenario | None = None,
    stops: Sequence[Stop] = (),
    sent: Sent | None = None,
    time_label: str = "t [s]",
) -> Path:
    """Write the figure of a run (PNG, :data:`SIZE` at :data:`DPI`) and return its path.

    Parameters are those of :func:`result_figure`; ``path`` is the PNG file (its folder is made).
    """
    figure = result_figure(result, title, scenario=scenario, stops=stops, sent=sent, time_label=time_label)
    return save_png(figure, path, dpi=DPI)


def result_figure(
    result: SimulationResult,
    title: str = "",
    *,
    scenario: Scenario | None = None,
    stops: Sequence[Stop] = (),
    sent: Sent | None = None,
    time_label: str = "t [s]",
) -> Figure:
    """The figure of a run: path, pose errors (linear and log), v, omega, wheel speeds.

    Parameters
    ----------
    result : SimulationResult
        The run; ``result.diverged_at`` is marked when set.
    title : str
        First line of the title [default: the scenario's name and title, else the run's name].
    scenario : Scenario, optional
        Supplies the gains (in the title), the vehicle (the applied v and omega are computed
        from the wheel columns with it) and the wheel-speed limit. Without it the vehicle is
        fitted to the rows where the limit did not act and the limit is read from the rows where
        it did (not known when it never acted).
    stops : sequence of Stop
        Gateway stops to mark on every panel.
    sent : Sent, optional
        The setpoints a gateway sent, drawn with v and omega.
    time_label : str
        Label of the time axes.
    """
    t = result["time"]
    limit = _limit(result, scenario)
    metrics = result.metrics()
    fig = new_figure(*SIZE, layout="constrained")
    axes = fig.subplots(3, 2)
    (path_ax, errors_ax), (v_ax, omega_ax), (wheels_ax, log_ax) = axes

    _path_panel(path_ax, result, stops)
    settling = (metrics.settling_x, metrics.settling_y, metrics.settling_theta)
    _errors_panel(errors_ax, result, settling)
    _log_errors_panel(log_ax, result, settling)
    applied = (
        body_velocity(result["omega_left"], result["omega_right"], limit.vehicle) if limit.vehicle else None
    )
    bounds = _velocity_bounds(limit)
    _velocity_panel(v_ax, result, "v", applied[0] if applied else None, sent.v if sent else None, bounds[0],
                    limit.wheel_max)  # fmt: skip
    _velocity_panel(omega_ax, result, "omega", applied[1] if applied else None, sent.omega if sent else None,
                    bounds[1], limit.wheel_max)  # fmt: skip
    _wheels_panel(wheels_ax, result, limit)
    for ax in (errors_ax, log_ax, v_ax, omega_ax, wheels_ax):
        _mark_events(ax, result.diverged_at, stops)
        ax.set_xlabel(time_label)
        if t.size:
            ax.set_xlim(float(np.nanmin(t)), float(np.nanmax(t)))
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    fig.suptitle(_title(result, title, scenario, limit))
    fig.draw_without_rendering()  # the panels' view limits, which the legends are judged in
    for ax in axes.flat:
        _legend_below(ax)
    fig.draw_without_rendering()  # the layout with the legends, which the labels are placed in
    _place_settling_labels(errors_ax)
    return fig


def _title(result: SimulationResult, title: str, scenario: Scenario | None, limit: _Limit) -> str:
    if not title and scenario is not None:
        title = f"{scenario.name}: {scenario.title}" if scenario.title else scenario.name
    parts = []
    if scenario is not None:
        gains = dataclasses.astuple(scenario.gains())
        parts.append(", ".join(f"k{i} = {k:.4g}" for i, k in enumerate(gains, start=1)))
    if limit.wheel_max > 0.0:
        parts.append(
            f"wheel limit ±{limit.wheel_max:.4g} rad/s" + (f" ({limit.source})" if limit.source else "")
        )
    elif limit.wheel_max == 0.0:
        parts.append("no wheel limit")
    else:
        parts.append(f"wheel limit not known ({limit.source})")
    if result.diverged_at is not None:
        parts.append(f"DIVERGED at t = {result.diverged_at:.3f} s")
    return f"{title or result.scenario}\n" + "   ·   ".join(parts)


def visible_legend(ax: Axes) -> tuple[list[Any], list[str]]:
    """The axes' legend handles and labels, of what can be seen in the panel only.

    Judged in the axes' view limits as they are now (draw the figure first, for autoscaling to
    have set them). A line none of whose points is inside the axes' view (or that is not drawn)
    is left out, as is a line another line of at least its width covers entirely (drawn later,
    the same points); a shaded span or a legend-only entry (no data, e.g. "never settles") is
    kept.
    """
    from matplotlib.lines import Line2D

    (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
    lines = [line for line in ax.get_lines() if line.get_visible()]
    handles, labels = ax.get_legend_handles_labels()
    kept_handles, kept_labels = [], []
    for handle, label in zip(handles, labels, strict=True):
        if isinstance(handle, Line2D) and len(handle.get_xdata()) > 0:
            if not _in_view(handle, x0, x1, y0, y1) or _covered(handle, lines):
                continue
        kept_handles.append(handle)
        kept_labels.append(label)
    return kept_handles, kept_labels


def _points(line: Any) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(line.get_xdata(), dtype=float)
    y = np.asarray(line.get_ydata(), dtype=float)
    if line.get_transform() != line.axes.transData:  # axhline and friends: x (or y) in axes units
        return np.broadcast_to(x, y.shape), y
    return np.broadcast_arrays(x, y)


def _in_view(line: Any, x0: float, x1: float, y0: float, y1: float) -> bool:
    x, y = _points(line)
    if line.get_transform() != line.axes.transData:
        return bool(np.any((y >= y0) & (y <= y1)))
    inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return bool(np.any(inside))


def _covered(line: Any, lines: list[Any]) -> bool:
    """Whether a line drawn over this one, at least as wide and solid, has the same points."""
    x, y = _points(line)
    order = {id(other): i for i, other in enumerate(lines)}
    for other in lines:
        if other is line or other.get_linestyle() not in ("-", "solid"):
            continue
        above = (other.get_zorder(), order[id(other)]) > (line.get_zorder(), order.get(id(line), -1))
        if not above or other.get_linewidth() < line.get_linewidth() or (other.get_alpha() or 1.0) < 1.0:
            continue
        ox, oy = _points(other)
        if ox.shape == x.shape and np.array_equal(ox, x, equal_nan=True) and np.allclose(
            oy, y, rtol=0.0, atol=1e-12 * max(1.0, float(np.nanmax(np.abs(y))) if y.size else 1.0),
            equal_nan=True,
        ):  # fmt: skip
            return True
    return False


def _legend_below(ax: Axes) -> None:
    """The axes' legend under its x label, outside the data (constrained layout makes room)."""
    handles, labels = visible_legend(ax)
    if handles:
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), borderaxespad=4.3,
                  ncols=3, fontsize="small", frameon=False)  # fmt: skip


def _finite(*arrays: np.ndarray) -> np.ndarray:
    values = np.concatenate([np.ravel(a) for a in arrays]) if arrays else np.empty(0)
    return values[np.isfinite(values)]


def path_limits(x: np.ndarray, y: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    """Limits (m) for an equal-axes path plot of points x, y: a margin round the data, and the
    short side padded (about the data's centre) to at least half the long one, so a straight
    line is not squashed into a strip."""
    xs, ys = _finite(x), _finite(y)
    if xs.size == 0 or ys.size == 0:
        return (-1.0, 1.0), (-1.0, 1.0)
    spans = [float(np.ptp(xs)), float(np.ptp(ys))]
    long_side = max(max(spans), 0.1)
    padded = [s + 0.1 * long_side for s in spans]
    half = [0.5 * max(s, 0.5 * max(padded)) for s in padded]
    centres = [0.5 * (float(xs.min()) + float(xs.max())), 0.5 * (float(ys.min()) + float(ys.max()))]
    return (centres[0] - half[0], centres[0] + half[0]), (centres[1] - half[1], centres[1] + half[1])


def _path_panel(ax: Axes, result: SimulationResult, stops: Sequence[Stop]) -> None:
    x, y, x_ref, y_ref = result["x"], result["y"], result["x_ref"], result["y_ref"]
    ax.plot(x_ref, y_ref, "--", color="tab:gray", label="reference")
    ax.plot(x, y, color="tab:blue", label="AGV")
    if x.size:
        ax.plot(x_ref[0], y_ref[0], "s", color="tab:gray", label="reference start")
        ax.plot(x[0], y[0], "o", color="tab:blue", label="AGV start")
    if stops:
        ax.plot([s.x for s in stops], [s.y for s in stops], "X", color="black", label="gateway stop")
    if result.diverged_at is not None and x.size:
        ax.plot(x[-1], y[-1], "x", color="tab:red", markersize=10, label="diverged")
    # the padded box as data limits (not fixed limits): equal axes then widen the short side
    # further to fill the panel, and nothing is clipped
    (x0, x1), (y0, y1) = path_limits(np.concatenate([x, x_ref]), np.concatenate([y, y_ref]))
    ax.update_datalim([(x0, y0), (x1, y1)])
    ax.margins(0.0)
    ax.autoscale_view()
    ax.set(xlabel="x [m]", ylabel="y [m]", title="path (world frame)")
    ax.set_aspect("equal", adjustable="datalim")


def _settling_label(name: str, when: float) -> str:
    return f"{name} never settles" if math.isinf(when) else f"{name} settles at {when:.2f} s"


_SETTLING_GID = "settling time"
"""The gid of a settling time's label (:func:`settling_label_rows` finds them by it)."""


def _settling_lines(ax: Axes, settling: Sequence[float], labelled: bool) -> None:
    """A vertical line at each error's settling time, in the error's colour, its time written by it."""
    from matplotlib.transforms import blended_transform_factory

    top = blended_transform_factory(ax.transData, ax.transAxes)
    for (_, name, color), when in zip(_ERRORS, settling, strict=True):
        label = _settling_label(name, when) if labelled else None
        if math.isinf(when):
            if labelled:
                ax.plot([], [], color=color, linestyle=":", label=label)
            continue
        ax.axvline(when, color=color, linestyle=":", linewidth=1.2, label=label)
        if labelled:  # the times are written once, in the linear panel, where they are stacked
            ax.text(when, 0.98, f" {name} {when:.2f} s ", transform=top, rotation=90, ha="right", va="top",
                    color=color, fontsize="x-small", gid=_SETTLING_GID,
                    bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.7, "pad": 0.5})  # fmt: skip


def settling_label_rows(ax: Axes) -> list[Any]:
    """The settling times' labels of a pose-error panel (text artists)."""
    return [text for text in ax.texts if text.get_gid() == _SETTLING_GID]


def _place_settling_labels(ax: Axes) -> None:
    """Stack the settling times' labels down the panel where side by side they would overlap.

    A label is written along its line, just left of it; where two lines are closer than the
    labels are wide (2.16 s and 2.33 s on a 35 s axis), the later one moves down below the
    earlier one's label.
    """
    texts = sorted(settling_label_rows(ax), key=lambda text: text.get_position()[0])
    if len(texts) < 2:
        return
    renderer = ax.figure.canvas.get_renderer()
    placed: list[Any] = []  # display boxes of the labels placed so far
    for text in texts:
        x = text.get_position()[0]
        for _ in range(len(texts)):
            box = text.get_window_extent(renderer)
            clash = [other for other in placed if box.overlaps(other)]
            if not clash:
                break
            lowest = min(other.y0 for other in clash)
            height_axes = ax.transAxes.inverted().transform((0.0, lowest))[1] - 0.01
            text.set_position((x, height_axes))
        placed.append(text.get_window_extent(renderer))


def _errors_panel(ax: Axes, result: SimulationResult, settling: Sequence[float]) -> None:
    t = result["time"]
    for column, name, color in _ERRORS:
        unit = "rad" if column == "theta_e" else "m"
        ax.plot(t, result[column], color=color, label=f"{name} [{unit}]")
    for band in sorted(set(SETTLING_TOLERANCE.values())):
        ax.axhspan(-band, band, color="tab:gray", alpha=0.25, label=f"settling band ±{band:g} (m, rad)")
    _settling_lines(ax, settling, labelled=True)
    ax.set(ylabel="x_e, y_e [m];  θ_e [rad]", title="pose error (robot frame)")


def _log_errors_panel(ax: Axes, result: SimulationResult, settling: Sequence[float]) -> None:
    t = result["time"]
    smallest = math.inf
    for column, name, color in _ERRORS:
        magnitude = np.abs(result[column])
        magnitude = np.where(magnitude > 0.0, magnitude, np.nan)  # log scale: no zeros
        positive = _finite(magnitude)
        if positive.size:
            smallest = min(smallest, float(positive.min()))
        ax.plot(t, magnitude, color=color, label=f"|{name}|")
    ax.set_yscale("log")
    for band in sorted(set(SETTLING_TOLERANCE.values())):
        ax.axhline(band, color="black", linestyle="--", linewidth=1.0, label=f"band {band:g}")
        if math.isfinite(smallest):
            ax.set_ylim(bottom=max(smallest, band * 1e-4) / 2)
    _settling_lines(ax, settling, labelled=False)
    ax.set(ylabel="|x_e|, |y_e| [m];  |θ_e| [rad]", title="pose error magnitude (log)")


def _intervals(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """(start, width) of the runs of ``on``; row k stands for [t_k, t_k+1) (the command is held)."""
    if t.size == 0 or not on.any():
        return []
    flags = np.concatenate([[False], on.astype(bool), [False]])
    starts = np.flatnonzero(~flags[:-1] & flags[1:])
    ends = np.flatnonzero(flags[:-1] & ~flags[1:])  # first row after the run
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    times = np.append(t, t[-1] + step)
    return [(float(times[a]), float(times[b] - times[a])) for a, b in zip(starts, ends, strict=True)]


def _shade_saturated(ax: Axes, result: SimulationResult) -> None:
    spans = _intervals(result["time"], np.asarray(result.saturated, dtype=bool))
    if spans:
        ax.broken_barh(spans, (0.0, 1.0), transform=ax.get_xaxis_transform(), color=_SATURATED_COLOR,
                       alpha=0.12, linewidth=0, label="limit acting")  # fmt: skip


def _velocity_bounds(limit: _Limit) -> tuple[float, float]:
    """What the wheel limit allows alone: |v| <= r w_max (omega = 0), |omega| <= 2 r w_max / b (v = 0)."""
    if limit.vehicle is None or not limit.wheel_max > 0.0:
        return math.nan, math.nan
    r, b = limit.vehicle.wheel_radius, limit.vehicle.track_width
    return r * limit.wheel_max, 2.0 * r * limit.wheel_max / b


def _velocity_panel(
    ax: Axes,
    result: SimulationResult,
    which: str,
    applied: np.ndarray | None,
    sent: np.ndarray | None,
    bound: float,
    limited: float,
) -> None:
    t = result["time"]
    symbol, unit = ("v", "m/s") if which == "v" else ("ω", "rad/s")
    _shade_saturated(ax, result)
    ax.plot(t, result[f"{which}_ref"], "--", color="tab:gray", linewidth=1.0, zorder=2.1,
            label=f"reference {symbol}_r")  # fmt: skip
    ax.plot(t, result[f"{which}_cmd"], **_COMMANDED_STYLE, label="commanded (law)")
    if applied is not None:
        ax.plot(t, applied, **_APPLIED_STYLE, label="applied (no limit)" if limited == 0.0 else
                "applied (after the limit)")  # fmt: skip
    if sent is not None and np.isfinite(sent).any():
        ax.plot(t, sent, color="tab:purple", linewidth=1.0, zorder=2.3, label="sent (setpoint)")
    actual = result[which]
    if np.isfinite(actual).any():
        ax.plot(t, actual, **_ACTUAL_STYLE, label="plant's actual")
    if math.isfinite(bound):
        formula = "r·ω_max" if which == "v" else "2r·ω_max/b"
        ax.axhline(bound, **_LIMIT_STYLE, label=f"limit {formula} = {bound:.3g} {unit}")
        ax.axhline(-bound, **_LIMIT_STYLE)
    name = "forward speed" if which == "v" else "yaw rate"
    ax.set(ylabel=f"{symbol} [{unit}]", title=f"{name} {symbol}")


def _wheels_panel(ax: Axes, result: SimulationResult, limit: _Limit) -> None:
    t = result["time"]
    _shade_saturated(ax, result)
    commanded = "commanded" if limit.wheel_max == 0.0 else "after the limit"
    ax.plot(t, result["omega_left"], color="tab:blue", label=f"left ({commanded})")
    ax.plot(t, result["omega_right"], color="tab:orange", label=f"right ({commanded})")
    v, omega = result["v"], result["omega"]
    if limit.vehicle is not None and np.isfinite(v).any():
        r, b = limit.vehicle.wheel_radius, limit.vehicle.track_width
        ax.plot(t, (v - 0.5 * b * omega) / r, ":", color="tab:blue", label="left, plant's actual")
        ax.plot(t, (v + 0.5 * b * omega) / r, ":", color="tab:orange", label="right, plant's actual")
    if limit.wheel_max > 0.0:
        ax.axhline(limit.wheel_max, **_LIMIT_STYLE, label=f"limit ±{limit.wheel_max:.4g} rad/s")
        ax.axhline(-limit.wheel_max, **_LIMIT_STYLE)
    ax.set(ylabel="wheel speed [rad/s]", title="wheel speeds")


def _mark_events(ax: Axes, diverged_at: float | None, stops: Sequence[Stop]) -> None:
    from matplotlib.transforms import blended_transform_factory

    bottom = blended_transform_factory(ax.transData, ax.transAxes)
    for i, stop in enumerate(stops):
        ax.axvline(stop.time, color="black", linestyle="-.", linewidth=1.0,
                   label="gateway stop" if i == 0 else None)  # fmt: skip
        ax.text(stop.time, 0.02, f" {stop.reason}", transform=bottom, rotation=90, ha="left", va="bottom",
                fontsize="x-small")  # fmt: skip
    if diverged_at is not None:
        ax.axvline(diverged_at, color="tab:red", linewidth=1.5, label=f"diverged at t = {diverged_at:.3f} s")


# -- the vehicle and the limit, from the scenario or from the rows ------------------------


def _limit(result: SimulationResult, scenario: Scenario | None) -> _Limit:
    if scenario is not None:
        vehicle = scenario.tracker_vehicle()
        return _Limit(vehicle, vehicle.wheel_speed_max, "")
    left, right = result["omega_left"], result["omega_right"]
    saturated = np.asarray(result.saturated, dtype=bool)
    peaks = np.maximum(np.abs(left), np.abs(right))[saturated]
    peaks = peaks[np.isfinite(peaks)]
    if peaks.size:
        wheel_max, source = float(np.median(peaks)), "from the rows where it acted"
    else:
        wheel_max, source = math.nan, "it never acted; --scenario gives it"
    return _Limit(_fitted_vehicle(result), wheel_max, source)


def _fitted_vehicle(result: SimulationResult) -> Vehicle | None:
    """Wheel radius and track width from the rows where the limit did not act, where the wheel
    speeds are the law's (v_cmd, omega_cmd) exactly; None when the rows do not determine them."""
    left, right = result["omega_left"], result["omega_right"]
    v, omega = result["v_cmd"], result["omega_cmd"]
    rows = ~np.asarray(result.saturated, dtype=bool) & np.isfinite(left + right + v + omega)
    total, difference = (left + right)[rows], (right - left)[rows]
    if not (np.dot(total, total) > 0.0 and np.dot(difference, difference) > 0.0):
        return None
    radius = 2.0 * float(np.dot(v[rows], total) / np.dot(total, total))
    radius_over_track = float(np.dot(omega[rows], difference) / np.dot(difference, difference))
    if not (radius > 0.0 and radius_over_track > 0.0):
        return None
    residual = (
        np.abs(0.5 * radius * total - v[rows]).max()
        + np.abs(radius_over_track * difference - omega[rows]).max()
    )
    scale = np.abs(v[rows]).max() + np.abs(omega[rows]).max()
    if not residual <= 1e-6 * scale:
        return None  # not a plain differential drive at this geometry: do not guess
    return Vehicle(radius, radius / radius_over_track)


# -- CSV files ----------------------------------------------------------------------------


def _log_columns() -> tuple[str, ...]:
    from ..mavlink.flightlog import LOG_COLUMNS  # imported when needed: the MAVLink layer is heavy

    return LOG_COLUMNS


def csv_kind(path: Path) -> str:
    """:data:`SIMULATE` or :data:`GATEWAY`, from the CSV's header (``agvfmu onboard log``'s CSV
    is a gateway log: its columns, then columns of its own).

    Raises
    ------
    AgvfmuError
        Naming the file and what is wrong: missing, a folder, not text, empty, or a header that
        is neither a simulate CSV's nor a gateway log's.
    """
    if not path.exists():
        raise AgvfmuError(f"{path}: no such file")
    if path.is_dir():
        raise AgvfmuError(f"{path}: is a folder, not a CSV file")
    try:
        with path.open(encoding="utf-8", newline="") as stream:
            header = next(csv.reader(stream), None)
    except UnicodeDecodeError:
        raise AgvfmuError(f"{path}: not a CSV file (not UTF-8 text)") from None
    except csv.Error as error:
        raise AgvfmuError(f"{path}: not a CSV file ({error})") from None
    except OSError as error:
        raise AgvfmuError(f"{path}: cannot read it ({error.strerror or error})") from None
    if not header:
        raise AgvfmuError(f"{path}: empty, not a CSV the tools wrote")
    columns = tuple(name.strip() for name in header)
    if columns == COLUMNS:
        return SIMULATE
    log_columns = _log_columns()
    if columns[: len(log_columns)] == log_columns:
        return GATEWAY  # a gateway's log, or the onboard log's (the same columns, then its own)
    closest = log_columns if len(set(columns) & set(log_columns)) > len(COLUMNS) else COLUMNS
    missing = [c for c in closest if c not in columns]
    what = "a gateway --log CSV" if closest is log_columns else "a simulate CSV"
    detail = (
        f"lacks {', '.join(missing[:4])}{', ...' if len(missing) > 4 else ''}"
        if missing
        else "has other or reordered columns"
    )
    raise AgvfmuError(
        f"{path}: not a CSV agvfmu simulate or gateway --log wrote (as {what}, its header {detail})"
    )


def read_run_csv(path: Path) -> CsvRun:
    """Read a simulate CSV or a gateway ``--log`` CSV back as a run.

    A simulate CSV gives every row; a last row that is not finite or beyond the divergence
    bound is the run's ``diverged_at`` (the simulation writes that row, then stops). A gateway
    log gives its tracking rows (state ``tracking``), its stops (each change from tracking to
    a ``stopped`` state) and the setpoints it sent.

    Raises
    ------
    AgvfmuError
        Naming the file and what is wrong (see :func:`csv_kind`; a row that is not numbers; no
        rows; a gateway log that never tracked).
    """
    kind = csv_kind(path)
    if kind == SIMULATE:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "input contained no data": said below, once
                data = read_csv(path)
        except (ValueError, OSError) as error:
            reason = str(error).split(";")[0]  # numpy's advice on its own arguments is not the user's
            raise AgvfmuError(f"{path}: not rows of {len(COLUMNS)} numbers ({reason})") from None
        if data.shape[0] == 0 or data.shape[1] != len(COLUMNS):
            raise AgvfmuError(f"{path}: a simulate CSV header but no rows of {len(COLUMNS)} numbers")
        _has_finite_rows(path, data)
        return CsvRun(path, kind, _result(path.stem, data, diverged_at=_divergence(data)))
    run = _read_gateway_log(path)
    _has_finite_rows(path, run.result.data)
    return run


def _has_finite_rows(path: Path, data: np.ndarray) -> None:
    """Refuse a table with nothing to draw: no row with a finite time and position."""
    columns = [COLUMNS.index(c) for c in ("time", "x", "y")]
    if not np.isfinite(data[:, columns]).all(axis=1).any():
        raise AgvfmuError(f"{path}: no row has a finite time and position (x, y): nothing to draw")


def _result(name: str, data: np.ndarray, diverged_at: float | None = None) -> SimulationResult:
    saturated = data[:, COLUMNS.index("saturated")] > 0.5
    return SimulationResult(name, data, saturated, diverged_at)


def _divergence(data: np.ndarray) -> float | None:
    last = data[-1]
    finite = np.isfinite(last[: COLUMNS.index("saturated")]).all()
    error = math.hypot(last[COLUMNS.index("x_e")], last[COLUMNS.index("y_e")])
    return None if finite and error <= divergence_bounds(data)[-1] else float(last[0])


def _read_gateway_log(path: Path) -> CsvRun:
    from ..mavlink.frames import omega_from_yaw_rate

    log_columns = _log_columns()
    state_at, numbers = log_columns.index("state"), [i for i, c in enumerate(log_columns) if c != "state"]
    rows: list[list[float]] = []
    sent: list[tuple[float, float]] = []
    stops: list[Stop] = []
    states: dict[str, None] = {}
    previous = ""
    v_sp, yaw_sp = log_columns.index("v_sp"), log_columns.index("yaw_rate_sp")
    x_at, y_at = COLUMNS.index("x"), COLUMNS.index("y")
    with path.open(encoding="utf-8", newline="") as stream:
        reader = csv.reader(stream)
        width = len(next(reader))  # the log's columns, and any an onboard log adds after them
        for line, fields in enumerate(reader, start=2):
            if len(fields) != width:
                raise AgvfmuError(f"{path}: line {line} has {len(fields)} fields, not {width}")
            try:
                values = {i: float(fields[i]) for i in numbers}
            except ValueError as error:
                raise AgvfmuError(f"{path}: line {line}: {error}") from None
            state = fields[state_at]
            states.setdefault(state, None)
            if state == "tracking":
                rows.append([values[i] for i in range(len(COLUMNS))])
                sent.append((values[v_sp], omega_from_yaw_rate(values[yaw_sp])))
            elif state.startswith("stopped") and previous == "tracking" and rows:
                stops.append(Stop(rows[-1][0], values[x_at], values[y_at], state))
            previous = state
    if not rows:
        seen = ", ".join(list(states)[:4]) or "none"
        raise AgvfmuError(f"{path}: a gateway log with no tracking rows (states: {seen})")
    data = np.asarray(rows, dtype=float)
    commands = np.asarray(sent, dtype=float)
    return CsvRun(path, GATEWAY, _result(path.stem, data), tuple(stops), Sent(commands[:, 0], commands[:, 1]))


def plot_csv(run: CsvRun, path: Path, scenario: Scenario | None = None) -> Path:
    """Write the figure of a run read by :func:`read_run_csv` (PNG) and return its path.

    ``scenario`` supplies the gains, the vehicle and the wheel limit (see :func:`result_figure`).
    """
    if scenario is not None:
        head = f"{scenario.name}: {scenario.title}" if scenario.title else scenario.name
    else:
        head = run.path.name
    if run.kind == GATEWAY:
        head = (
            f"{head} (gateway log {run.path.name}: its tracking rows)" if scenario else f"gateway log {head}"
        )
    return plot_result(
        run.result, path, head, scenario=scenario, stops=run.stops, sent=run.sent,
        time_label="reference time t [s]" if run.kind == GATEWAY else "t [s]",
    )  # fmt: skip
