"""The pure numerics of agvfmu: no I/O, no clock, no logging, no globals, no numpy needed.

This subpackage is what the FMUs carry inside their resources, so it depends on the Python
standard library only (numpy is imported lazily, and only when arrays are passed in).
"""

from .angles import wrap_angle
from .kinematics import arc_displacement, body_velocity, saturate_wheel_speeds, sinc, wheel_speeds
from .law import (
    Command,
    ReferenceSample,
    TrackerOutput,
    TrackingError,
    backstepping_command,
    law_equations,
    lyapunov,
    lyapunov_rate,
    track,
    tracking_error,
)
from .params import DEFAULT_GAINS, PAPER_CIRCLE_GAINS, PAPER_LINEAR_GAINS, Gains, Vehicle
from .plant import DiffDrivePlant, PlantOptions
from .response import DelayPredictor, Response, RoverModel
from .trajectory import (
    Arc,
    ConstantCurvature,
    Line,
    Reference,
    Route,
    format_route,
    make_reference,
    parse_route,
    route_from_table,
    route_table,
)

__all__ = [
    "wrap_angle",
    "arc_displacement",
    "body_velocity",
    "saturate_wheel_speeds",
    "sinc",
    "wheel_speeds",
    "Command",
    "ReferenceSample",
    "TrackerOutput",
    "TrackingError",
    "backstepping_command",
    "law_equations",
    "lyapunov",
    "lyapunov_rate",
    "track",
    "tracking_error",
    "PAPER_CIRCLE_GAINS",
    "DEFAULT_GAINS",
    "PAPER_LINEAR_GAINS",
    "Gains",
    "Vehicle",
    "DiffDrivePlant",
    "PlantOptions",
    "DelayPredictor",
    "Response",
    "RoverModel",
    "Arc",
    "ConstantCurvature",
    "Line",
    "Reference",
    "Route",
    "format_route",
    "make_reference",
    "parse_route",
    "route_from_table",
    "route_table",
]
