"""A faulty AGVTracker for the tests: its fmi2DoStep raises, so pythonfmu returns fmi2Fatal.

It declares the tracker's interface, so the project's own build makes it
(``build_fmu("AGVTracker", out_dir, source_dir=<this folder>)``), with the status guard as
its binary. When the environment variable ``AGVFMU_TEST_CALLS`` names a file, every FMI call
that reaches this Python code is appended to it: a test reads there which calls got through
the guard. The agvfmu slaves never raise; this one does on purpose.
"""

import os

from agvfmu.fmi.interface import TRACKER
from agvfmu.fmi.slave import AgvSlave

FAULT = "deliberate fault of the test slave"


class AGVTracker(AgvSlave):
    """The tracker's variables, zero outputs, and a do_step that raises."""

    interface = TRACKER

    def output_getter(self, name):
        return lambda: 0.0

    def _record(self, call):
        path = os.environ.get("AGVFMU_TEST_CALLS")
        if path:
            with open(path, "a", encoding="utf-8") as calls:
                calls.write(call + "\n")

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._record("setup_experiment")
        super().setup_experiment(start_time, stop_time, tolerance)

    def get_real(self, vrs):
        self._record("get_real")
        return super().get_real(vrs)

    def set_real(self, vrs, values):
        self._record("set_real")
        super().set_real(vrs, values)

    def do_step(self, current_time, step_size):
        self._record("do_step")
        raise RuntimeError(FAULT)

    def terminate(self):
        self._record("terminate")
