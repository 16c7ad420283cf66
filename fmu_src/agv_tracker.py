"""AGVTracker: the backstepping trajectory-tracking law as an FMI 2.0 co-simulation slave.

A thin adapter: inputs and parameters in, :func:`agvfmu.core.track` evaluated, outputs out.
The outputs depend directly on the inputs (direct feedthrough): after the inputs of a
communication point are set, the outputs read at that same point are the command for it.
Its variables are declared in :data:`agvfmu.fmi.interface.TRACKER`.
"""

import math
from dataclasses import fields
from operator import itemgetter

from agvfmu.core import Gains, ReferenceSample, TrackerOutput, Vehicle, track
from agvfmu.fmi.interface import TRACKER
from agvfmu.fmi.slave import AgvSlave

INPUTS = TRACKER.inputs
GAINS = tuple(f.name for f in fields(Gains))
GEOMETRY = tuple(f.name for f in fields(Vehicle))
CONFIGURATION = frozenset(GAINS + GEOMETRY)
READ_INPUTS = itemgetter(*INPUTS)
STOPPED = TrackerOutput(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)


class AGVTracker(AgvSlave):
    """Backstepping trajectory tracker for a differential-drive AGV (agvfmu).

    A non-finite input gives zero wheel speeds (and zero commands and errors) for as long as
    it lasts; the step is reported with fmi2Discard and a log line naming the input. So does a
    law whose output overflows on finite inputs: a non-finite output is never reported OK.
    """

    interface = TRACKER
    discard_advances_time = True  # stateless: the zero command was applied for the step

    def __init__(self, **kwargs):
        self._output = None
        self._config = None
        self._bad_input = None
        self._bad_output = None
        super().__init__(**kwargs)

    def output_getter(self, name):
        index = TrackerOutput._fields.index(name)
        return lambda: self._evaluate()[index]

    def on_values_set(self, names):
        self._output = None
        self._bad_output = None
        if not CONFIGURATION.isdisjoint(names):
            self._config = None

    def _configuration(self):
        if self._config is None:
            gains = Gains(*(self.value(k) for k in GAINS))
            vehicle = Vehicle(*(self.value(k) for k in GEOMETRY))
            self._config = (gains, vehicle)
        return self._config

    def _evaluate(self):
        if self._output is None:
            gains, vehicle = self._configuration()
            self._bad_input = self.first_non_finite(INPUTS)
            if self._bad_input is not None:
                self._output = STOPPED
            else:
                x_r, y_r, th_r, v_r, w_r, dv_r, dw_r, x, y, th = READ_INPUTS(self._values)
                reference = ReferenceSample(x_r, y_r, th_r, v_r, w_r, dv_r, dw_r)
                output = track(reference, x, y, th, gains, vehicle)
                if not math.isfinite(sum(output[:-1])):  # the law overflowed on finite inputs
                    values = output._asdict()
                    del values["saturated"]
                    self._bad_output = ", ".join(f"{n} = {v!r}" for n, v in values.items())
                    output = STOPPED
                self._output = output
        return self._output

    def configure(self):
        self._config = None
        self._output = None
        self._configuration()

    def advance(self, current_time, step_size):
        self._evaluate()
        if self._bad_input is not None:
            return f"input {self._bad_input} is not finite: zero wheel speeds were commanded"
        if self._bad_output is not None:
            return f"the law's output is not finite ({self._bad_output}): zero wheel speeds were commanded"
        return None

    def restore_internal_state(self, state):
        self._output = None
        self._config = None
