"""AGVReference: reference trajectories (line, arc/circle, warehouse route) as an FMI 2.0 slave.

A thin adapter over :func:`agvfmu.core.make_reference`. The outputs are functions of time:
after ``doStep(t, h)`` they are the reference at t + h.
Its variables are declared in :data:`agvfmu.fmi.interface.REFERENCE`.

Route selection, by the String parameter ``route``:

* ``""`` (empty, the default): constant curvature from the start pose (``x_ref0``,
  ``y_ref0``, ``theta_ref0``) at ``v_ref0`` and ``omega_ref0``: a straight line when
  omega_ref0 = 0, an arc or circle otherwise.
* ``"line 4; arc 1 90; line 2; ..."``: a route of straight and circular segments (an arc is
  ``arc RADIUS_M ANGLE_DEG``, left turns positive) from the start pose, driven at the cruise
  speed ``v_ref0`` with half-cosine start and stop ramps of ``ramp_time`` seconds.

The same route in numbers, for hosts that cannot set a String: the table ``route_length_i``,
``route_radius_i``, ``route_angle_i`` (i = 1 ... 16), row i a line (length m, 0, 0) or an arc
(0, radius m, angle rad), unused rows 0. Set the string or the table, not both.
"""

import math

from agvfmu.core import make_reference
from agvfmu.fmi.interface import REFERENCE, route_of_values
from agvfmu.fmi.slave import AgvSlave

ARGUMENTS = tuple(
    spec.name for spec in REFERENCE.variables if spec.causality == "parameter" and spec.encodes is None
)


class AGVReference(AgvSlave):
    """Reference trajectory generator: lines, arcs and warehouse routes (agvfmu)."""

    interface = REFERENCE

    def __init__(self, **kwargs):
        self._reference = None
        self._sample = None
        super().__init__(**kwargs)

    def output_getter(self, name):
        index = REFERENCE.outputs.index(name)  # ReferenceSample's order
        return lambda: self._current()[index]

    def on_values_set(self, names):
        self._reference = None
        self._sample = None

    def _model(self):
        if self._reference is None:
            arguments = {k: self.value(k) for k in ARGUMENTS}
            table = route_of_values(self._values)
            if table and arguments["route"].strip():
                raise ValueError("route is set both as a string and as the route table: set one of them")
            self._reference = make_reference(**{**arguments, "route": table or arguments["route"]})
        return self._reference

    def _current(self):
        if self._sample is None:
            self._sample = self._model().sample(self._time)
        return self._sample

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        super().setup_experiment(start_time, stop_time, tolerance)
        self._sample = None

    def configure(self):
        self._reference = None
        self._model()

    def advance(self, current_time, step_size):
        upcoming = self._model().sample(current_time + step_size)
        if not math.isfinite(sum(upcoming)):  # a non-finite output is never OK
            return (
                f"the reference at t = {current_time + step_size!r} s is not finite: the step was not taken"
            )
        self._sample = upcoming  # the time moves on to current_time + step_size
        return None

    def restore_internal_state(self, state):
        self._reference = None
        self._sample = None
