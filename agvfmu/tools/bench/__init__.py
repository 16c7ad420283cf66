"""Benchmarks, all in one place: importable functions that measure and return figures.

``core`` (the law, the co-simulation loop and its floor, the batch simulator), ``native`` (the
native tracker in a C host and in fmpy) and ``gateway`` (the MAVLink gateway's latency over
loopback) measure; ``figures`` declares every figure, size and target and judges; ``run`` runs
the groups into the JSON ``agvfmu bench --json`` writes; ``readme`` renders the README's table
from the committed results file. Nothing here is a pass/fail test.
"""

from .figures import FIGURES, GROUPS, SIZES, TARGETS, derive, judge
from .run import machine, run_benchmarks, select_groups

__all__ = [
    "FIGURES",
    "GROUPS",
    "SIZES",
    "TARGETS",
    "derive",
    "judge",
    "machine",
    "run_benchmarks",
    "select_groups",
]
