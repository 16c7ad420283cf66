"""AGVPlant: a differential-drive AGV (unicycle driven by wheel speeds) as an FMI 2.0 slave.

A thin adapter over :class:`agvfmu.core.DiffDrivePlant`. The wheel speeds given at a
communication point are held over the step (zero-order hold) and the pose advances along the
exact arc; the vehicle-response options (all off by default) add a motor limit, a dead time, a
first-order wheel lag, a wheel acceleration limit and seeded measurement noise.
The outputs are states: they do not depend directly on the inputs.
Its variables are declared in :data:`agvfmu.fmi.interface.PLANT`.
"""

import math
from dataclasses import fields

from agvfmu.core import DiffDrivePlant, PlantOptions, Vehicle
from agvfmu.fmi.interface import PLANT, WHEEL_SIGNALS
from agvfmu.fmi.slave import AgvSlave

POSE = ("x0", "y0", "theta0")
GEOMETRY = ("wheel_radius", "track_width")
OPTIONS = tuple(f.name for f in fields(PlantOptions))
WHEEL_INPUTS = frozenset(WHEEL_SIGNALS)
OUTPUTS = {"x": 0, "y": 1, "theta": 2, "v": 0, "omega": 1}
REACH_LIMIT = 1e100
"""Largest distance (m) or turn (rad) one step may command; far beyond any vehicle, far below overflow."""


class AGVPlant(AgvSlave):
    """Differential-drive AGV plant with optional vehicle-response effects (agvfmu)."""

    interface = PLANT

    def __init__(self, **kwargs):
        self._plant = None
        super().__init__(**kwargs)

    def output_getter(self, name):
        index = OUTPUTS[name]
        if name in ("v", "omega"):
            return lambda: self._model().velocity[index]
        return lambda: self._model().measured_pose[index]

    def on_values_set(self, names):
        if not WHEEL_INPUTS.issuperset(names):
            self._plant = None

    def _model(self):
        if self._plant is None:
            vehicle = Vehicle(*(self.value(k) for k in GEOMETRY))
            options = PlantOptions(**{k: self.value(k) for k in OPTIONS})
            self._plant = DiffDrivePlant(*(self.value(k) for k in POSE), vehicle, options)
        return self._plant

    def configure(self):
        self._plant = None
        self._model()

    def advance(self, current_time, step_size):
        bad = self.first_non_finite(WHEEL_SIGNALS)
        if bad is not None:
            return f"input {bad} is not finite: the step was not taken"
        plant = self._model()
        left, right = (self.value(k) for k in WHEEL_SIGNALS)
        vehicle = plant.vehicle
        # how far (m, rad) the commanded wheels could take the pose in this step: beyond any
        # sane bound the result would overflow, so the step is refused before it is taken
        reach = max(abs(left), abs(right)) * vehicle.wheel_radius * max(1.0, 2.0 / vehicle.track_width)
        if not reach * step_size <= REACH_LIMIT:
            return (
                f"wheel speeds {left!r}, {right!r} rad/s would carry the pose beyond {REACH_LIMIT:g} "
                "in one step (its outputs would not be finite): the step was not taken"
            )
        plant.step(current_time, step_size, left, right)
        if not math.isfinite(sum(plant.measured_pose) + sum(plant.velocity)):  # never reported OK
            raise ArithmeticError(f"the pose {plant.measured_pose} is no longer finite")
        return None

    def internal_state(self):
        return None if self._invalid is not None else self._model().get_state()

    def restore_internal_state(self, state):
        self._plant = None
        if state is not None:
            self._model().set_state(state)
