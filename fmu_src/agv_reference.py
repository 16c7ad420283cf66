"""AGVReference: reference trajectories (line, arc/circle, warehouse route) as an FMI 2.0 slave.

A thin adapter over :func:`agvfmu.core.make_reference`. The outputs are functions of time:
after ``doStep(t, h)`` they are the reference at t + h.

Route selection, by the String parameter ``route``:

* ``""`` (empty, the default): constant curvature from the start pose (``x_ref0``,
  ``y_ref0``, ``theta_ref0``) at ``v_ref0`` and ``omega_ref0``: a straight line when
  omega_ref0 = 0, an arc or circle otherwise.
* ``"line 4; arc 1 90; line 2; ..."``: a route of straight and circular segments (an arc is
  ``arc RADIUS_M ANGLE_DEG``, left turns positive) from the start pose, driven at the cruise
  speed ``v_ref0`` with half-cosine start and stop ramps of ``ramp_time`` seconds.
"""

from pythonfmu import DefaultExperiment

from agvfmu.core import make_reference
from agvfmu.fmi_slave import AgvSlave, VariableSpec

PARAMETERS = ("x_ref0", "y_ref0", "theta_ref0", "v_ref0", "omega_ref0", "route", "ramp_time")
OUTPUTS = (
    ("x_ref", "Position", "Reference position x in the world frame"),
    ("y_ref", "Position", "Reference position y in the world frame"),
    ("theta_ref", "Angle", "Reference heading, counter-clockwise from +x (not wrapped)"),
    ("v_ref", "Velocity", "Reference forward speed v_r"),
    ("omega_ref", "AngularVelocity", "Reference yaw rate omega_r"),
    ("dv_ref", "Acceleration", "Time derivative of v_r"),
    ("domega_ref", "AngularAcceleration", "Time derivative of omega_r (within a segment)"),
)


class AGVReference(AgvSlave):
    """Reference trajectory generator: lines, arcs and warehouse routes (agvfmu)."""

    description = (
        "Reference trajectories for AGV tracking: constant curvature (line, arc, circle) or a "
        "warehouse route of lines and arcs with start and stop ramps."
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._reference = None
        self._sample = None
        for name, declared_type, start, description in (
            ("x_ref0", "Position", 0.0, "Start position x of the reference"),
            ("y_ref0", "Position", 0.0, "Start position y of the reference"),
            ("theta_ref0", "Angle", 0.0, "Start heading of the reference"),
            ("v_ref0", "Velocity", 0.2, "Speed v_r (the cruise speed of a route)"),
            (
                "omega_ref0",
                "AngularVelocity",
                0.0,
                "Yaw rate omega_r of a constant-curvature reference (unused by a route)",
            ),
        ):
            self.declare(VariableSpec(name, "Real", "parameter", description, declared_type, start))
        self.declare(
            VariableSpec(
                "route",
                "String",
                "parameter",
                "Empty: constant curvature; else 'line L; arc R DEG; ...'",
                start="",
            )
        )
        self.declare(
            VariableSpec(
                "ramp_time",
                "Real",
                "parameter",
                "Duration of a route's start and stop ramps (>= 0)",
                "Time",
                1.0,
                min=0.0,
            )
        )
        for index, (name, declared_type, description) in enumerate(OUTPUTS):
            self.declare(
                VariableSpec(
                    name,
                    "Real",
                    "output",
                    description,
                    declared_type,
                    depends_on=(),
                    initial_depends_on=PARAMETERS,
                ),
                getter=self._output_getter(index),
            )

    def _output_getter(self, index):
        return lambda: self._current()[index]

    def on_value_set(self, name):
        self._reference = None
        self._sample = None

    def _model(self):
        if self._reference is None:
            self._reference = make_reference(*(self.value(k) for k in PARAMETERS))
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
        self._sample = None  # the time moves on to current_time + step_size
        return None

    def restore_internal_state(self, state):
        self._reference = None
        self._sample = None
