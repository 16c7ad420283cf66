"""Gain tuning: search k1..k4 for a scenario family, report the comparison, write the outputs.

* :mod:`.search`: the family, the cost, the differential-evolution search (serially or on
  Dask) and the summary of one gain set on the family;
* :mod:`.report`: the tuned gains against the scenario's, measure by measure (tracking cost
  and penalty apart), in words and as a Markdown report;
* :mod:`.output`: the tuned scenario as TOML, the report and the figure as files.
"""

from .output import plot_tuning, scenario_toml, write_outputs
from .report import changes, report_markdown, summary
from .search import (
    DEFAULT_WHEEL_LIMIT,
    LOG10_BOUNDS,
    GainReport,
    TuningOptions,
    TuningResult,
    evaluate_gains,
    family_poses,
    gain_report,
    nominal_run,
    run_costs,
    simulate_family,
    tracking_costs,
    tune,
    tuning_legs,
)

__all__ = [
    "DEFAULT_WHEEL_LIMIT",
    "LOG10_BOUNDS",
    "GainReport",
    "TuningOptions",
    "TuningResult",
    "evaluate_gains",
    "family_poses",
    "gain_report",
    "nominal_run",
    "run_costs",
    "simulate_family",
    "tracking_costs",
    "tune",
    "tuning_legs",
    "changes",
    "report_markdown",
    "summary",
    "plot_tuning",
    "scenario_toml",
    "write_outputs",
]
