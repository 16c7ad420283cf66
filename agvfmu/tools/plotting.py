"""The paper's figures for one run: path against reference, pose errors, v and omega."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed

import matplotlib.pyplot as plt  # noqa: E402

from ..sim.simulation import SETTLING_TOLERANCE, SimulationResult  # noqa: E402

__all__ = ["plot_result"]


def plot_result(result: SimulationResult, path: Path, title: str = "") -> Path:
    """Write a 2x2 figure (PNG) of a run and return its path.

    Panels: the path in the world frame with the reference; x_e, y_e, theta_e against time
    with the settling band; v and omega (commanded and reference) against time; the wheel
    speeds against time.
    """
    t = result["time"]
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5), layout="constrained")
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
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
