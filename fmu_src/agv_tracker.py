"""AGVTracker: the backstepping trajectory-tracking law as an FMI 2.0 co-simulation slave.

A thin adapter: inputs and parameters in, :func:`agvfmu.core.track` evaluated, outputs out.
The outputs depend directly on the inputs (direct feedthrough): after the inputs of a
communication point are set, the outputs read at that same point are the command for it.
"""

from operator import itemgetter

from pythonfmu import DefaultExperiment

from agvfmu.core import Gains, ReferenceSample, TrackerOutput, Vehicle, track
from agvfmu.fmi_slave import AgvSlave, VariableSpec, geometry_parameters

REFERENCE_INPUTS = (
    ("x_ref", "Position", "Reference position x in the world frame"),
    ("y_ref", "Position", "Reference position y in the world frame"),
    ("theta_ref", "Angle", "Reference heading, counter-clockwise from +x (any multiple of 2 pi)"),
    ("v_ref", "Velocity", "Reference forward speed v_r"),
    ("omega_ref", "AngularVelocity", "Reference yaw rate omega_r (counter-clockwise positive)"),
    ("dv_ref", "Acceleration", "Time derivative of v_r (0 if unknown)"),
    ("domega_ref", "AngularAcceleration", "Time derivative of omega_r (0 if unknown)"),
)
POSE_INPUTS = (
    ("x", "Position", "Measured position x in the world frame"),
    ("y", "Position", "Measured position y in the world frame"),
    ("theta", "Angle", "Measured heading, counter-clockwise from +x (any multiple of 2 pi)"),
)
INPUTS = tuple(name for name, _, _ in REFERENCE_INPUTS + POSE_INPUTS)
GAINS = ("k1", "k2", "k3", "k4")
GEOMETRY = ("wheel_radius", "track_width", "wheel_speed_max")
CONFIGURATION = frozenset(GAINS + GEOMETRY)
READ_INPUTS = itemgetter(*INPUTS)
POSITION_INPUTS = ("x_ref", "y_ref", "x", "y", "theta")
OMEGA_INPUTS = POSITION_INPUTS + ("theta_ref", "v_ref", "omega_ref")

# output -> (declared type, description, inputs it depends on, parameters its value depends on)
OUTPUTS = {
    "omega_left": (
        "AngularVelocity",
        "Left wheel speed command (after the wheel-speed limit)",
        INPUTS,
        GAINS + GEOMETRY,
    ),
    "omega_right": (
        "AngularVelocity",
        "Right wheel speed command (after the wheel-speed limit)",
        INPUTS,
        GAINS + GEOMETRY,
    ),
    "v_cmd": ("Velocity", "Forward speed the law asks for (before the limit)", INPUTS, GAINS),
    "omega_cmd": (
        "AngularVelocity",
        "Yaw rate the law asks for (before the limit)",
        OMEGA_INPUTS,
        ("k3", "k4"),
    ),
    "x_e": ("Position", "Tracking error ahead of the robot (robot frame)", POSITION_INPUTS, ()),
    "y_e": ("Position", "Tracking error to the left of the robot (robot frame)", POSITION_INPUTS, ()),
    "theta_e": ("Angle", "Heading error wrap(theta_ref - theta) in (-pi, pi]", ("theta_ref", "theta"), ()),
}


STOPPED = TrackerOutput(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)


class AGVTracker(AgvSlave):
    """Backstepping trajectory tracker for a differential-drive AGV (agvfmu).

    A non-finite input gives zero wheel speeds (and zero commands and errors) for as long as
    it lasts; the step is reported with fmi2Discard and a log line naming the input.
    """

    discard_advances_time = True  # stateless: the zero command was applied for the step

    description = (
        "Backstepping, Lyapunov-based time-varying feedback law for differential-drive AGVs: "
        "reference pose and velocities and measured pose in, wheel speeds out."
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._output = None
        self._config = None
        self._bad_input = None
        for name, declared_type, description in REFERENCE_INPUTS + POSE_INPUTS:
            self.declare(VariableSpec(name, "Real", "input", description, declared_type, 0.0))
        gains = (
            ("k1", "DimensionlessGain", 1.4, "Gain k1 of the virtual error xbar_e (> 0)"),
            ("k2", "RateGain", 1.4, "Gain k2: convergence rate of xbar_e (> 0)"),
            ("k3", "InverseAreaGain", 25.0, "Gain k3: weight of y_e in the yaw-rate law (> 0)"),
            ("k4", "RateGain", 5.0, "Gain k4: heading-error feedback (> 0)"),
        )
        for name, declared_type, start, description in gains:
            self.declare(VariableSpec(name, "Real", "parameter", description, declared_type, start, min=1e-9))
        for spec in geometry_parameters():
            self.declare(spec)
        self.declare(
            VariableSpec(
                "wheel_speed_max",
                "Real",
                "parameter",
                "Wheel-speed limit; both wheels scaled by one factor (0 = none)",
                "AngularVelocity",
                0.0,
                min=0.0,
            )
        )
        for name, (declared_type, description, inputs, parameters) in OUTPUTS.items():
            self.declare(
                VariableSpec(
                    name,
                    "Real",
                    "output",
                    description,
                    declared_type,
                    depends_on=inputs,
                    initial_depends_on=inputs + parameters,
                ),
                getter=self._output_getter(name),
            )
        self.declare(
            VariableSpec(
                "saturated",
                "Boolean",
                "output",
                "True when the wheel-speed limit scaled this command",
                depends_on=INPUTS,
                initial_depends_on=INPUTS + GAINS + GEOMETRY,
            ),
            getter=self._output_getter("saturated"),
        )

    def _output_getter(self, name):
        index = TrackerOutput._fields.index(name)
        return lambda: self._evaluate()[index]

    def on_values_set(self, names):
        self._output = None
        if not CONFIGURATION.isdisjoint(names):
            self._config = None

    def on_value_set(self, name):
        self.on_values_set((name,))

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
                self._output = track(reference, x, y, th, gains, vehicle)
        return self._output

    def configure(self):
        self._config = None
        self._output = None
        self._configuration()

    def advance(self, current_time, step_size):
        self._evaluate()
        if self._bad_input is not None:
            return f"input {self._bad_input} is not finite: zero wheel speeds were commanded"
        return None

    def restore_internal_state(self, state):
        self._output = None
        self._config = None
