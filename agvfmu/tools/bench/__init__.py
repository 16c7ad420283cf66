"""Benchmarks, all in one place: importable functions that measure and return figures.

``core`` (the law, the co-simulation loop and its floor, the batch simulator), ``native`` (the
native tracker in a C host and in fmpy) and ``gateway`` (the MAVLink gateway's latency over
loopback). ``agvfmu bench`` prints them; nothing here is a pass/fail test.
"""

from .core import TARGETS, machine, run_benchmarks

__all__ = ["TARGETS", "machine", "run_benchmarks"]
