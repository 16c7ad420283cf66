"""AGVPlant: a differential-drive AGV (unicycle driven by wheel speeds) as an FMI 2.0 slave.

A thin adapter over :class:`agvfmu.core.DiffDrivePlant`. The wheel speeds given at a
communication point are held over the step (zero-order hold) and the pose advances along the
exact arc; the vehicle-response options (all off by default) add a motor limit, a dead time, a
first-order wheel lag, a wheel acceleration limit and seeded measurement noise.
The outputs are states: they do not depend directly on the inputs.
"""

from pythonfmu import DefaultExperiment

from agvfmu.core import DiffDrivePlant, PlantOptions, Vehicle
from agvfmu.fmi_slave import AgvSlave, VariableSpec, geometry_parameters

POSE = ("x0", "y0", "theta0")
GEOMETRY = ("wheel_radius", "track_width")
# PlantOptions field -> (declared type or None for Integer, start, description)
OPTIONS = {
    "wheel_speed_max": ("AngularVelocity", 0.0, "Motor limit, each wheel clipped to +-limit (0 = none)"),
    "wheel_accel_max": ("AngularAcceleration", 0.0, "Wheel angular acceleration limit (0 = none)"),
    "wheel_lag": ("Time", 0.0, "Time constant of the first-order wheel-speed lag (0 = none)"),
    "dead_time": ("Time", 0.0, "Delay between a wheel command and its action (0 = none)"),
    "v0": ("Velocity", 0.0, "Initial forward speed (initial wheel speeds)"),
    "omega0": ("AngularVelocity", 0.0, "Initial yaw rate (initial wheel speeds)"),
    "noise_position_std": ("Position", 0.0, "Std. deviation of the noise on measured x and y"),
    "noise_heading_std": ("Angle", 0.0, "Std. deviation of the noise on measured theta"),
    "noise_seed": (None, 0, "Seed of the measurement-noise generator"),
    "internal_step": ("Time", 1e-3, "Largest internal step when wheel dynamics are on"),
}
NOISE = ("noise_position_std", "noise_heading_std", "noise_seed")
WHEEL_INPUTS = frozenset(("omega_left", "omega_right"))
WHEELS0 = ("v0", "omega0") + GEOMETRY


class AGVPlant(AgvSlave):
    """Differential-drive AGV plant with optional vehicle-response effects (agvfmu)."""

    description = (
        "Differential-drive AGV: wheel speeds in, pose and body velocity out; exact arc per step "
        "for a zero-order-hold input, optional dead time, lag, limits and measurement noise."
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._plant = None
        for name, description in (
            ("omega_left", "Left wheel speed command"),
            ("omega_right", "Right wheel speed command"),
        ):
            self.declare(VariableSpec(name, "Real", "input", description, "AngularVelocity", 0.0))
        for name, declared_type, description in (
            ("x0", "Position", "Initial position x"),
            ("y0", "Position", "Initial position y"),
            ("theta0", "Angle", "Initial heading, counter-clockwise from +x"),
        ):
            self.declare(VariableSpec(name, "Real", "parameter", description, declared_type, 0.0))
        for spec in geometry_parameters():
            self.declare(spec)
        for name, (declared_type, start, description) in OPTIONS.items():
            kind = "Real" if declared_type else "Integer"
            minimum = None if name in ("v0", "omega0") else (1e-9 if name == "internal_step" else 0)
            self.declare(
                VariableSpec(name, kind, "parameter", description, declared_type, start, min=minimum)
            )
        outputs = (
            ("x", "Position", "Measured position x (true position plus noise)", ("x0",) + NOISE),
            ("y", "Position", "Measured position y (true position plus noise)", ("y0",) + NOISE),
            ("theta", "Angle", "Measured heading, integrated (not wrapped), plus noise", ("theta0",) + NOISE),
            ("v", "Velocity", "Forward speed of the wheels' current speeds", WHEELS0),
            ("omega", "AngularVelocity", "Yaw rate of the wheels' current speeds", WHEELS0),
        )
        for index, (name, declared_type, description, parameters) in enumerate(outputs):
            self.declare(
                VariableSpec(
                    name,
                    "Real",
                    "output",
                    description,
                    declared_type,
                    depends_on=(),
                    initial_depends_on=parameters,
                ),
                getter=self._output_getter(index),
            )

    def _output_getter(self, index):
        if index < 3:
            return lambda: self._model().measured_pose[index]
        return lambda: self._model().velocity[index - 3]

    def on_values_set(self, names):
        if not WHEEL_INPUTS.issuperset(names):
            self._plant = None

    def on_value_set(self, name):
        self.on_values_set((name,))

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
        bad = self.first_non_finite(("omega_left", "omega_right"))
        if bad is not None:
            return f"input {bad} is not finite: the step was not taken"
        self._model().step(current_time, step_size, self.value("omega_left"), self.value("omega_right"))
        return None

    def internal_state(self):
        return None if self._invalid is not None else self._model().get_state()

    def restore_internal_state(self, state):
        self._plant = None
        if state is not None:
            self._model().set_state(state)
