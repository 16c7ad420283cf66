"""Reference trajectories: pose, v_r, omega_r, dv_r and domega_r at any time t.

Two kinds, both frozen data with a ``sample(t)`` method returning a
:class:`~agvfmu.core.law.ReferenceSample`:

* :class:`ConstantCurvature`: a unicycle driven at constant v_r, omega_r from a start pose (a
  straight line when omega_r = 0, an arc or circle otherwise). Exact closed form.
* :class:`Route`: a warehouse route of :class:`Line` and :class:`Arc` segments driven at a
  cruise speed with a smooth (half-cosine) start and stop ramp.

Route grammar (the ``route`` string parameter of the AGVReference FMU and of scenario files)::

    line LENGTH_M ; arc RADIUS_M ANGLE_DEG ; ...

An arc's angle is positive for a left (counter-clockwise) turn; degrees are the edge unit and
are converted once, in :func:`parse_route`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

from .kinematics import arc_displacement
from .law import ReferenceSample
from .params import check_finite

__all__ = [
    "ConstantCurvature",
    "Line",
    "Arc",
    "Route",
    "parse_route",
    "format_route",
    "route_table",
    "route_from_table",
    "make_reference",
    "Reference",
    "tightest_turn",
]


@dataclass(frozen=True, slots=True)
class ConstantCurvature:
    """Reference at constant speed and yaw rate from a start pose at t = t0.

    Attributes
    ----------
    x0, y0, theta0 : float
        Start pose: m, m, rad.
    v : float
        v_r, m/s.
    omega : float
        omega_r, rad/s (0 = straight line).
    t0 : float
        Time at which the reference is at the start pose, s. The motion is defined for any t
        (also before t0), so a co-simulation can start anywhere.
    """

    x0: float = 0.0
    y0: float = 0.0
    theta0: float = 0.0
    v: float = 0.0
    omega: float = 0.0
    t0: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x0", "y0", "theta0", "v", "omega", "t0"):
            check_finite("ConstantCurvature", name, getattr(self, name))

    def sample(self, t: float) -> ReferenceSample:
        """Reference at time t (s); dv_r = domega_r = 0."""
        tau = t - self.t0
        dx, dy = arc_displacement(self.theta0, self.v * tau, self.omega * tau)
        return ReferenceSample(
            self.x0 + dx, self.y0 + dy, self.theta0 + self.omega * tau, self.v, self.omega, 0.0, 0.0
        )


@dataclass(frozen=True, slots=True)
class Line:
    """A straight segment of a route; length in m (> 0)."""

    length: float

    def __post_init__(self) -> None:
        if check_finite("Line", "length", self.length) <= 0.0:
            raise ValueError(f"Line.length must be > 0, got {self.length!r}")

    @property
    def curvature(self) -> float:
        return 0.0


@dataclass(frozen=True, slots=True)
class Arc:
    """A circular segment of a route: radius in m (> 0), signed turn angle in rad (left > 0)."""

    radius: float
    angle: float

    def __post_init__(self) -> None:
        if check_finite("Arc", "radius", self.radius) <= 0.0:
            raise ValueError(f"Arc.radius must be > 0, got {self.radius!r}")
        if check_finite("Arc", "angle", self.angle) == 0.0:
            raise ValueError("Arc.angle must not be 0 (use a Line)")

    @property
    def length(self) -> float:
        return self.radius * abs(self.angle)

    @property
    def curvature(self) -> float:
        return math.copysign(1.0 / self.radius, self.angle)


Segment = Line | Arc


def parse_route(spec: str) -> tuple[Segment, ...]:
    """Segments from a route string such as ``"line 4; arc 1 90; line 2"`` (see module doc)."""
    segments: list[Segment] = []
    for number, part in enumerate(spec.split(";"), start=1):
        words = part.split()
        if not words:
            continue
        kind, args = words[0].lower(), words[1:]
        try:
            values = [float(a) for a in args]
        except ValueError:
            raise ValueError(f"route segment {number} ({part.strip()!r}): numbers expected") from None
        if kind == "line" and len(values) == 1:
            segments.append(Line(values[0]))
        elif kind == "arc" and len(values) == 2:
            segments.append(Arc(values[0], math.radians(values[1])))
        else:
            raise ValueError(
                f"route segment {number} ({part.strip()!r}): expected 'line LENGTH' or 'arc RADIUS ANGLE_DEG'"
            )
    if not segments:
        raise ValueError(f"route {spec!r} has no segments")
    return tuple(segments)


def format_route(segments: tuple[Segment, ...]) -> str:
    """The route string for segments (inverse of :func:`parse_route`)."""
    parts = []
    for seg in segments:
        if isinstance(seg, Line):
            parts.append(f"line {seg.length:.17g}")
        else:
            parts.append(f"arc {seg.radius:.17g} {math.degrees(seg.angle):.17g}")
    return "; ".join(parts)


def route_table(
    segments: tuple[Segment, ...], rows: int
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The segments as a fixed-size numeric table: (lengths, radii, angles), ``rows`` each.

    Row i is a line as (length m, 0, 0), an arc as (0, radius m, signed angle rad); rows after
    the last segment are (0, 0, 0). The numbers are the segments' own, so
    :func:`route_from_table` gives the same segments back, bit for bit.
    """
    if len(segments) > rows:
        raise ValueError(f"route of {len(segments)} segments: the table has {rows} rows")
    table = [(s.length, 0.0, 0.0) if isinstance(s, Line) else (0.0, s.radius, s.angle) for s in segments]
    table += [(0.0, 0.0, 0.0)] * (rows - len(segments))
    lengths, radii, angles = zip(*table, strict=True) if table else ((), (), ())
    return tuple(lengths), tuple(radii), tuple(angles)


def route_from_table(
    lengths: tuple[float, ...], radii: tuple[float, ...], angles: tuple[float, ...]
) -> tuple[Segment, ...]:
    """The segments of a numeric route table (see :func:`route_table`); () for an empty one.

    Raises ValueError naming the row (counted from 1) that is neither a line, an arc nor empty,
    or an empty row followed by a segment.
    """
    segments: list[Segment] = []
    ended = 0
    for row, (length, radius, angle) in enumerate(zip(lengths, radii, angles, strict=True), start=1):
        if length == 0.0 and radius == 0.0 and angle == 0.0:
            ended = ended or row
            continue
        if ended:
            raise ValueError(f"route table row {row} follows the empty row {ended}: rows must be consecutive")
        if not (radius == 0.0 and angle == 0.0) and length != 0.0:
            raise ValueError(
                f"route table row {row} ({length!r}, {radius!r}, {angle!r}): a line is (length, 0, 0), "
                "an arc (0, radius, angle)"
            )
        try:
            segments.append(Line(length) if radius == 0.0 and angle == 0.0 else Arc(radius, angle))
        except ValueError as error:
            raise ValueError(f"route table row {row}: {error}") from None
    return tuple(segments)


@dataclass(frozen=True)
class Route:
    """A warehouse route: line and arc segments at a cruise speed with start and stop ramps.

    The speed rises from 0 to ``cruise_speed`` over ``ramp_time`` as a half cosine (so dv_r
    is continuous and returns to 0), cruises, and falls back to 0 so that the route ends at
    rest exactly at its end. Before ``t0`` the reference waits at the start pose; after the
    end it stays at the end pose, both with zero velocity.

    At a join between segments the pose and heading are continuous but the curvature jumps:
    omega_r = kappa v_r steps by (kappa_next - kappa) v_r and the tracker sees that step. The
    impulse in domega_r at the join is not delivered; dv_r and domega_r = kappa dv_r are those
    of the segment being driven (at a join, of the segment that starts there).

    Attributes
    ----------
    segments : tuple of Line and Arc
    cruise_speed : float
        m/s, > 0.
    ramp_time : float
        s, >= 0 (0 = speed steps). The route must be at least ``cruise_speed * ramp_time``
        long, or ValueError says so.
    x0, y0, theta0, t0 : float
        Start pose (m, m, rad) and start time (s).
    """

    segments: tuple[Segment, ...]
    cruise_speed: float = 0.5
    ramp_time: float = 1.0
    x0: float = 0.0
    y0: float = 0.0
    theta0: float = 0.0
    t0: float = 0.0
    _starts: tuple[tuple[float, float, float, float], ...] = field(init=False, repr=False)
    _s_starts: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("Route.segments must not be empty")
        for name in ("x0", "y0", "theta0", "t0"):
            check_finite("Route", name, getattr(self, name))
        if check_finite("Route", "cruise_speed", self.cruise_speed) <= 0.0:
            raise ValueError(f"Route.cruise_speed must be > 0, got {self.cruise_speed!r}")
        if check_finite("Route", "ramp_time", self.ramp_time) < 0.0:
            raise ValueError(f"Route.ramp_time must be >= 0, got {self.ramp_time!r}")
        if self.length < self.cruise_speed * self.ramp_time:
            raise ValueError(
                f"Route of {self.length:g} m is shorter than its two ramps need "
                f"(cruise_speed * ramp_time = {self.cruise_speed * self.ramp_time:g} m)"
            )
        starts = []
        s_starts = []
        x, y, theta, s = self.x0, self.y0, self.theta0, 0.0
        for seg in self.segments:
            starts.append((x, y, theta, seg.curvature))
            s_starts.append(s)
            turn = seg.curvature * seg.length
            dx, dy = arc_displacement(theta, seg.length, turn)
            x, y, theta, s = x + dx, y + dy, theta + turn, s + seg.length
        object.__setattr__(self, "_starts", tuple(starts))
        object.__setattr__(self, "_s_starts", tuple(s_starts))

    @property
    def length(self) -> float:
        """Total length of the route, m."""
        return math.fsum(seg.length for seg in self.segments)

    @property
    def duration(self) -> float:
        """Time from start to stop, s."""
        return self.length / self.cruise_speed + self.ramp_time

    def progress(self, t: float) -> tuple[float, float, float]:
        """Arc length s (m), speed ds/dt (m/s) and acceleration (m/s^2) at time t."""
        vc, ramp = self.cruise_speed, self.ramp_time
        tau = t - self.t0
        total = self.duration
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if tau >= total:
            return self.length, 0.0, 0.0
        ramp_distance = 0.5 * vc * ramp
        if tau < ramp:
            a = math.pi / ramp
            return (
                0.5 * vc * (tau - math.sin(a * tau) / a),
                0.5 * vc * (1.0 - math.cos(a * tau)),
                0.5 * vc * a * math.sin(a * tau),
            )
        cruise_end = total - ramp
        if tau < cruise_end:
            return ramp_distance + vc * (tau - ramp), vc, 0.0
        a = math.pi / ramp
        u = tau - cruise_end
        return (
            self.length - ramp_distance + 0.5 * vc * (u + math.sin(a * u) / a),
            0.5 * vc * (1.0 + math.cos(a * u)),
            -0.5 * vc * a * math.sin(a * u),
        )

    def sample(self, t: float) -> ReferenceSample:
        """Reference at time t (s)."""
        s, v, dv = self.progress(t)
        i = max(0, min(bisect.bisect_right(self._s_starts, s) - 1, len(self.segments) - 1))
        x, y, theta, kappa = self._starts[i]
        ds = s - self._s_starts[i]
        turn = kappa * ds
        dx, dy = arc_displacement(theta, ds, turn)
        return ReferenceSample(x + dx, y + dy, theta + turn, v, kappa * v, dv, kappa * dv)


Reference = ConstantCurvature | Route


def make_reference(
    x_ref0: float,
    y_ref0: float,
    theta_ref0: float,
    v_ref0: float,
    omega_ref0: float,
    route: str | tuple[Segment, ...] = "",
    ramp_time: float = 1.0,
) -> Reference:
    """The reference the AGVReference FMU and the scenario files describe.

    An empty ``route`` gives :class:`ConstantCurvature` from the start pose at v_ref0,
    omega_ref0. A route string (see module doc), or its segments (as :func:`route_from_table`
    gives them), gives a :class:`Route` from the start pose with cruise speed v_ref0 and the
    given ramp time; omega_ref0 is then not used.
    """
    segments = route if isinstance(route, tuple) else parse_route(route) if route.strip() else ()
    if segments:
        return Route(
            segments,
            cruise_speed=v_ref0,
            ramp_time=ramp_time,
            x0=x_ref0,
            y0=y_ref0,
            theta0=theta_ref0,
        )
    return ConstantCurvature(x_ref0, y_ref0, theta_ref0, v_ref0, omega_ref0)


def tightest_turn(reference: Reference) -> float:
    """Radius of the reference's tightest turn, m (inf for a straight line, 0 for a turn in place)."""
    if isinstance(reference, ConstantCurvature):
        if reference.omega == 0.0:
            return math.inf
        return abs(reference.v / reference.omega)
    radii = [segment.radius for segment in reference.segments if isinstance(segment, Arc)]
    return min(radii, default=math.inf)
