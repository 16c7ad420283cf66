"""The onboard script: what a run needs (:class:`OnboardPlan`) and the Lua text generated from it.

:func:`make_onboard_plan` reads what the gateway reads (a trajectory spec, a vehicle file, a
gains file: :func:`agvfmu.mavlink.plan.make_plan`, :func:`agvfmu.sim.vehiclefile.load_vehicle`)
and refuses what the gateway refuses (a turn tighter than the vehicle can drive:
:func:`agvfmu.mavlink.compensate.check_turns`). :func:`generate_script` prints the traced
kernels (:mod:`.kernels`, :mod:`.lua`) into the hand-written glue (``template.lua``) with the
plan's constants, and declares the script's parameters (:data:`PARAMETERS`), stop causes
(:data:`CAUSES`) and log messages (:data:`MESSAGES`) once, for the script, the command line and
the log reader alike.

The script's parameters are its own table (``param:add_table``, prefix ``AGV_``): the gains,
``AGV_ENABLE`` (1 starts a run on a vehicle armed in GUIDED, 0 stops it), the trajectory's
start (``AGV_ABS``: placed on the vehicle's pose when the run starts, as the gateway does by
default, or as given in metres east and north of the EKF origin), the duration, the limits and
the fault bounds of :class:`agvfmu.mavlink.safety.FaultLimits`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from .._version import __version__
from ..core import ConstantCurvature, Gains, Response, Route, Vehicle
from ..core.plant import DEAD_TIME_TOLERANCE
from ..core.response import _ALIGN_TOLERANCE, ChannelAlignment
from ..core.trajectory import Reference
from ..mavlink.ardupilot import GUIDED, HOLD, MODE_NAMES
from ..mavlink.frames import Pose
from ..mavlink.safety import FINAL_STOP_SETPOINTS, FaultLimits
from .kernels import OnboardKernels, onboard_kernels
from .lua import lua_kernel, lua_number, lua_program

__all__ = [
    "OnboardPlan", "Parameter", "Cause", "Message", "CAUSES", "MESSAGES", "TABLE_KEY",
    "PREFIX", "TRACKING", "ONBOARD_INTERNAL_STEP", "MAX_SUBSTEPS", "UPDATE_STALE", "make_onboard_plan",
    "generate_script", "parameter_defaults", "cause",
]  # fmt: skip

TABLE_KEY = 73
"""The script's ``param:add_table`` key (0-200, one per script on a vehicle)."""
PREFIX = "AGV_"
"""The prefix of the script's parameters."""

ONBOARD_INTERNAL_STEP = 0.02
"""s: the shortest sub-step of the onboard predictor's model (the gateway's is the vehicle file's,
1 ms from identify). ArduPilot lets one update of a script run 10,000 Lua instructions
(SCR_VM_I_COUNT) and stops the script beyond; a sub-step of the model takes about 220 (the car's).
With 1 ms a 50 Hz tick took 20 sub-steps (8,000 instructions in Lua 5.4); with 20 ms a tick
takes one or two."""

MAX_SUBSTEPS = 20
"""The most sub-steps the predictor's model takes in one update: after a gap longer than
``MAX_SUBSTEPS * ONBOARD_INTERNAL_STEP`` (0.4 s) its sub-steps are longer than the Python
model's (the one place the script's numbers may differ from the gateway's), so the worst update
stays below 7,000 instructions however late it comes."""

UPDATE_STALE = 0.5
"""s: AGV_STALE's default: a run stops when two of the script's updates are further apart (the
gateway's stale pose). SITL on this loaded 2-core machine stalled the scripting thread for up to
1.3 s of simulated time (0.33 s of wall time at speed-up 4); a vehicle's own autopilot should not."""

TRACKING = 1
"""The state code of a tracking row in the log (a stop's code is its :class:`Cause`'s)."""


@dataclass(frozen=True)
class Parameter:
    """One of the script's parameters: its name after the prefix, its default, what it does."""

    name: str
    default: float
    description: str

    @property
    def full_name(self) -> str:
        return PREFIX + self.name


@dataclass(frozen=True)
class Cause:
    """Why a run stopped (or did not start): its code in the log, its key and its message.

    ``text`` is a C format of the two numbers the script keeps with a stop (``A``, ``B`` in the
    log), except for ``mode``, whose one ``%s`` is the mode's name.
    """

    code: int
    key: str
    text: str
    severity: int = 4
    """MAV_SEVERITY of its STATUSTEXT (4 warning, 3 error, 6 info)."""
    fault: bool = False
    """A fault (the run ends because something is wrong), not a stop asked for or a condition."""


@dataclass(frozen=True)
class Message:
    """One ``logger:write`` message of the script: name, labels, format."""

    name: str
    labels: tuple[str, ...]
    format: str


_CAUSES = (
    ("tracked", "tracked %g s", 6, False),
    ("stopped", "AGV_ENABLE set to 0", 6, False),
    ("mode", "mode %s, not GUIDED", 4, False),
    ("disarmed", "disarmed", 4, False),
    ("ekf", "EKF unhealthy", 4, False),
    ("no_position", "no EKF position", 4, False),
    ("stale", "no update for %.2f s", 4, False),
    ("pose_not_finite", "pose not finite", 3, True),
    ("pose_jump", "pose jumped %.2f m", 3, True),
    ("law_not_finite", "law output not finite", 3, True),
    ("diverging", "diverging: error %.2f m", 3, True),
    ("heading", "heading error %+.2f rad", 3, True),
    ("pinned", "commands pinned %.2f s", 3, True),
    ("history", "predictor history short", 3, True),
    ("gains", "AGV_K1..K4 must be > 0", 4, False),
    ("no_speed_limit", "no speed limit: set AGV_SPD_MAX", 4, False),
    ("no_yaw_rate_limit", "no turn limit: set AGV_YAW_MAX", 4, False),
)
CAUSES = tuple(
    Cause(code, key, text, severity, fault)
    for code, (key, text, severity, fault) in enumerate(_CAUSES, start=TRACKING + 1)
)
"""Every cause, with its code (from 2; 1 is tracking). The STATUSTEXT of a stop is
``AGV: run N stop: TEXT``; of a refused start ``AGV: not started: TEXT``."""


def cause(key: str) -> Cause:
    return next(c for c in CAUSES if c.key == key)


MESSAGES = (
    Message("AGVR", ("R", "X0", "Y0", "H0", "SM", "YM", "K1", "K2", "K3", "K4", "Ld", "Ab"), "HffffffffffB"),
    Message("AGVT", ("R", "N", "T", "XR", "YR", "HR", "VR", "WR", "X", "Y", "H", "St"), "HIfffffffffB"),
    Message("AGVC", ("R", "N", "DV", "DW", "VC", "WC", "WL", "WW", "Sa", "VS", "YS"), "HIffffffBff"),
    Message("AGVE", ("R", "N", "XE", "YE", "HE", "XL", "YL", "HL", "Ld"), "HIfffffff"),
    Message("AGVM", ("R", "N", "TM", "XM", "YM", "HM", "EX", "EY", "EH"), "HIfffffff"),
    Message("AGVS", ("R", "N", "St", "X", "Y", "H", "A", "B"), "HIBfffff"),
)
"""The script's log messages (each row of a run is keyed by run R and tick N):

* AGVR, once per run: its start pose X0, Y0, H0 (m, m, rad), speed and yaw-rate limits SM, YM
  (m/s, rad/s), gains K1..K4, the prediction's lead Ld (s), Ab = 1 for absolute placement;
* AGVT, AGVC, AGVE, AGVM, every tick: the reference at the law's instant T (s of the run, lead
  included), the measured pose, the state; its rates DV, DW, the law's v, omega (VC, WC) and
  wheel speeds (WL, WW), saturation, what was sent (VS m/s, YS rad/s clockwise, MAVLink's
  sign); the law's errors and the pose it was given (XL, YL, HL), the lead; the reference at the
  measured pose's own instant TM and the error there (EX, EY, EH);
* AGVS, a stop: its cause St (:data:`CAUSES`), the pose, the cause's two numbers A, B.
"""


def _parameters(
    gains: Gains, duration: float, absolute: bool, limits: FaultLimits, speed_max: float, yaw_rate_max: float,
    exit_hold: bool,
) -> tuple[Parameter, ...]:  # fmt: skip
    return (
        Parameter("ENABLE", 0.0, "1 starts a run (a vehicle armed in GUIDED), 0 stops it; 0 at boot"),
        Parameter("K1", gains.k1, "gain k1 (> 0), read when a run starts"),
        Parameter("K2", gains.k2, "gain k2 (> 0), 1/s"),
        Parameter("K3", gains.k3, "gain k3 (> 0)"),
        Parameter("K4", gains.k4, "gain k4 (> 0), rad/s"),
        Parameter("ABS", 1.0 if absolute else 0.0, "trajectory start: 0 placed on the vehicle, 1 as given"),
        Parameter("DUR", duration, "reference time to track, s (0 = until stopped)"),
        Parameter("SPD_MAX", speed_max, "speed limit, m/s (0 = WP_SPEED; never above it)"),
        Parameter("YAW_MAX", yaw_rate_max, "yaw-rate limit, rad/s (0 = ATC_STR_RAT_MAX, else 2)"),
        Parameter("MAX_ERR", limits.max_error, "fault: position error above the smallest, m"),
        Parameter("HDG_MAX", limits.heading_error_max, "fault: heading error after convergence, rad"),
        Parameter("PIN_TIME", limits.pinned_time, "fault: commands pinned at a limit for, s"),
        Parameter("JUMP", limits.jump_margin, "fault: a pose jump beyond the speed limit's, m"),
        Parameter("STALE", UPDATE_STALE, "stop: updates further apart than this, s"),
        Parameter("LOG", 1.0, "1 logs every tick (logger:write AGVT, AGVC, AGVE, AGVM)"),
        Parameter("EXIT", 1.0 if exit_hold else 0.0, "1: HOLD after a run (if still GUIDED), 0: stay"),
        Parameter("VBIAS", 1.0, "1: ask the speed less the bias of the reported speed (vehicle file)"),
    )


@dataclass(frozen=True)
class OnboardPlan:
    """Everything one onboard script is generated from.

    Attributes
    ----------
    title : str
        What is tracked (for messages).
    reference : ConstantCurvature or Route
        In the scenario's frame, from t = 0.
    start_pose : Pose
        The scenario's robot start pose (the reference is placed so that it lands on the vehicle).
    gains : Gains
        The defaults of AGV_K1..AGV_K4.
    vehicle : Vehicle
        The tracker's geometry and wheel-speed limit.
    response : Response or None
        The vehicle's response (a vehicle file), with no pose delay: onboard the pose is read
        where it is estimated (the EKF's own delay is in the measured dead times).
    predict : bool
        Feed the law the pose predicted over the dead times (needs ``response``).
    duration : float
        AGV_DUR's default, s.
    rate : float
        The script's rate, Hz.
    absolute, speed_max, yaw_rate_max, fault_limits, exit_hold
        The defaults of AGV_ABS, AGV_SPD_MAX, AGV_YAW_MAX, the fault bounds, AGV_EXIT.
    """

    title: str
    reference: Reference
    start_pose: Pose
    gains: Gains
    vehicle: Vehicle
    response: Response | None = None
    predict: bool = False
    duration: float = 0.0
    rate: float = 50.0
    absolute: bool = False
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0
    fault_limits: FaultLimits = field(default_factory=FaultLimits)
    exit_hold: bool = True

    def __post_init__(self) -> None:
        if self.predict and self.response is None:
            raise ValueError("prediction needs the vehicle's response (--vehicle FILE)")
        if not (math.isfinite(self.rate) and 1.0 <= self.rate <= 100.0):
            raise ValueError(f"the script's rate must be 1-100 Hz, got {self.rate!r}")
        for name in ("duration", "speed_max", "yaw_rate_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")

    @property
    def period_ms(self) -> int:
        return max(1, round(1000.0 / self.rate))

    @property
    def alignment(self) -> ChannelAlignment | None:
        """The delay line the script holds the quicker channel in (None without prediction)."""
        if not self.predict or self.response is None:
            return None
        return ChannelAlignment(self.response)

    @property
    def model(self) -> Response | None:
        """The predictor's model: the aligned response with the lead taken out (both dead times 0)."""
        alignment = self.alignment
        return None if alignment is None else alignment.response.lead_model()[1]

    @property
    def lead(self) -> float:
        """s ahead of the measured pose that the law's pose and reference stand for."""
        alignment = self.alignment
        return 0.0 if alignment is None else alignment.response.lead_model()[0]

    @property
    def parameters(self) -> tuple[Parameter, ...]:
        return _parameters(
            self.gains, self.duration, self.absolute, self.fault_limits, self.speed_max, self.yaw_rate_max,
            self.exit_hold,
        )  # fmt: skip

    def kernels(self) -> OnboardKernels:
        v = self.vehicle
        return onboard_kernels(isinstance(self.reference, Route), v.wheel_radius, v.track_width,
                               self.response, self.model)  # fmt: skip


def parameter_defaults(plan: OnboardPlan) -> dict[str, float]:
    """The script's parameters (full names) and their defaults."""
    return {p.full_name: p.default for p in plan.parameters}


def make_onboard_plan(
    spec: str,
    vehicle_file: str | Path | None = None,
    gains_file: str | Path | None = None,
    predict: bool | None = None,
    rate: float = 50.0,
    duration: float | None = None,
) -> OnboardPlan:
    """The plan for a trajectory spec (the gateway's ``--trajectory`` grammar), as the gateway makes it.

    Without ``gains_file`` the gains are the gateway's :data:`~agvfmu.core.params.FIELD_GAINS`;
    ``predict`` defaults to on with a vehicle file; ``duration`` to the scenario's stop time.

    Raises
    ------
    AgvfmuError
        A bad spec, gains file or vehicle file, or a turn tighter than the vehicle can drive.
    """
    from ..core.params import FIELD_GAINS
    from ..mavlink.compensate import check_turns
    from ..mavlink.plan import make_plan
    from ..sim.vehiclefile import load_vehicle

    plan = make_plan(spec, gains_file, FIELD_GAINS)
    response = load_vehicle(vehicle_file).response if vehicle_file is not None else None
    if predict and response is None:
        raise ValueError("prediction needs the vehicle's response (--vehicle FILE)")
    check_turns(plan.reference(), response)
    onboard = None
    if response is not None:
        step = max(response.internal_step, ONBOARD_INTERNAL_STEP)
        onboard = dataclasses.replace(response, pose_delay=0.0, internal_step=step)
    scenario = plan.scenario
    return OnboardPlan(
        title=f"{scenario.name}: {scenario.title}" if scenario.title else scenario.name,
        reference=plan.reference(),
        start_pose=plan.start_pose,
        gains=plan.gains(),
        vehicle=scenario.tracker_vehicle(),
        response=onboard,
        predict=response is not None if predict is None else predict,
        duration=scenario.stop_time if duration is None else duration,
        rate=rate,
    )


# -- the text -----------------------------------------------------------------------------

_TEMPLATE = "template.lua"


def _template() -> str:
    return resources.files(__package__).joinpath(_TEMPLATE).read_text(encoding="utf-8")


def _blocks(text: str, keep: dict[str, bool]) -> str:
    """Keep or drop each ``--@@BEGIN NAME@@ ... --@@END NAME@@`` block (nested blocks allowed)."""
    out: list[str] = []
    stack: list[bool] = []
    for line in text.split("\n"):
        begin = re.fullmatch(r"\s*--@@BEGIN (\w+)@@", line)
        end = re.fullmatch(r"\s*--@@END (\w+)@@", line)
        if begin:
            stack.append(keep[begin.group(1)])
        elif end:
            stack.pop()
        elif all(stack):
            out.append(line)
    if stack:
        raise ValueError("template: a block is not closed")
    return "\n".join(out)


def _literal(value: float | int | bool | str) -> str:
    """A constant as Lua text: floats always with a point or an exponent, strings quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return _lua_string(value)
    return lua_number(value)


def _lua_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'


def _array(name: str, values: list[float]) -> str:
    return f"local {name} = {{ {', '.join(lua_number(v) for v in values)} }}"


def _constants(plan: OnboardPlan) -> tuple[dict[str, float | int | bool | str], list[str]]:
    """The plan's constants (written into the script's text where they are used) and its arrays."""
    v, ref, start = plan.vehicle, plan.reference, plan.start_pose
    values: dict[str, float | int | bool | str] = {
        "PERIOD_MS": plan.period_ms, "FINAL_STOP_SETPOINTS": FINAL_STOP_SETPOINTS,
        "WHEEL_RADIUS": v.wheel_radius, "TRACK_WIDTH": v.track_width, "WHEEL_SPEED_MAX": v.wheel_speed_max,
        "REF_X0": ref.x0, "REF_Y0": ref.y0, "REF_THETA0": ref.theta0,
        "START_X": start.x, "START_Y": start.y, "START_THETA": start.theta,
        "LEAD": plan.lead, "POSE_DELAY": plan.response.pose_delay if plan.response is not None else 0.0,
        "CONVERGED_ERROR": plan.fault_limits.converged_error,
        "CONVERGED_TIME": plan.fault_limits.converged_time,
        "GUIDED": GUIDED, "HOLD": HOLD, "TABLE_KEY": TABLE_KEY,
        "MAX_SUBSTEPS": MAX_SUBSTEPS,
        "READY_TEXT": f"ready: {plan.title}"[:44],
    }  # fmt: skip
    values.update({f"CAUSE_{c.key.upper()}": c.code for c in CAUSES})
    arrays: list[str] = []
    if isinstance(ref, Route):
        values.update(
            SEG_N=len(ref.segments), ROUTE_SPEED=ref.cruise_speed, ROUTE_RAMP=ref.ramp_time,
            ROUTE_DURATION=ref.duration, ROUTE_LENGTH=ref.length,
        )  # fmt: skip
        arrays += [
            _array("SEG_S", list(ref._s_starts)),
            _array("SEG_LEN", [s.length for s in ref.segments]),
            _array("SEG_KAPPA", [s.curvature for s in ref.segments]),
        ]
    else:
        assert isinstance(ref, ConstantCurvature)
        values.update(REF_V=ref.v, REF_OMEGA=ref.omega)
    model, alignment = plan.model, plan.alignment
    if model is not None and alignment is not None:
        period = plan.period_ms * 1e-3
        horizon = plan.lead + model.pose_delay
        per_tick = (math.ceil(period / model.internal_step) if model.has_dynamics else 1) + 2
        longest = max(alignment.holds)
        values.update(
            HAS_DYNAMICS=model.has_dynamics, INTERNAL_STEP=model.internal_step, SPEED_GAIN=model.speed_gain,
            SPEED_DEAD_TIME=model.speed_dead_time, YAW_DEAD_TIME=model.yaw_dead_time,
            DEAD_TIME_TOLERANCE=DEAD_TIME_TOLERANCE,
            HISTORY=2 * (math.ceil((horizon + 3.0 * period) / period) * per_tick) + 16,
            ALIGN=2 * math.ceil(longest / period) + 8, ALIGN_TOLERANCE=_ALIGN_TOLERANCE,
            ALIGN_LONGEST=longest,
            HOLD_SPEED=alignment.holds[0], HOLD_YAW=alignment.holds[1],
        )  # fmt: skip
    return values, arrays


def _header(plan: OnboardPlan) -> str:
    response = "none (the law's command is sent as it is)"
    if plan.response is not None:
        r = plan.response
        response = (
            f"speed dead time {r.speed_dead_time:.4g} s, yaw dead time {r.yaw_dead_time:.4g} s, "
            f"turn radius min {r.turn_radius_min:.4g} m; prediction {'on' if plan.predict else 'off'}"
        )
    params = "\n".join(f"--   {p.full_name:<13} {p.default:<10.6g} {p.description}" for p in plan.parameters)
    return f"""-- agvfmu onboard script: backstepping trajectory tracking on ArduPilot Rover (GUIDED).
-- GENERATED by agvfmu {__version__} (agvfmu onboard script); do not edit, regenerate.
-- Trajectory: {plan.title}
-- Vehicle response: {response}
-- Needs: ArduPilot Rover with Lua scripting (SCR_ENABLE 1; verified on 4.7.0-dev); runs at {plan.rate:g} Hz.
-- Parameters (table key {TABLE_KEY}):
{params}
-- Every stop sends zero speed and turn rate and says why (STATUSTEXT "AGV: ...").
-- The law, the reference, the pose conversion, the limits, the command mapping and the
-- predictor's arithmetic are traced from agvfmu's Python (agvfmu/onboard/kernels.py)."""


def generate_script(plan: OnboardPlan) -> str:
    """The Lua text of the onboard script for ``plan``."""
    from ..fmi.native.trace import INPUTS
    from ..fmi.native.trace import PARAMETERS as TRACKER_PARAMETERS

    kernels = plan.kernels()
    join = next((k for k in kernels.kernels if k.name == "agv_route_join"), None)
    if join is not None and tuple(n for n, _ in join.parameters) != (
        "x",
        "y",
        "theta",
        "s",
        "length",
        "curvature",
    ):
        raise RuntimeError(f"agv_route_join's parameters changed: {join.parameters}")
    text = "\n".join(
        [lua_program(kernels.tracker, "agv_tracker", INPUTS + TRACKER_PARAMETERS,
                     "agvfmu.core: error_equations, law_equations, wheel_speeds, saturation_equations")]
        + [lua_kernel(k) for k in kernels.kernels]
    )  # fmt: skip
    params = "\n".join(
        f"  {{ {_lua_string(p.name)}, {lua_number(p.default)} }}, -- {p.description}" for p in plan.parameters
    )
    constants, arrays = _constants(plan)
    filled = {name: _literal(value) for name, value in constants.items()}
    filled.update(
        HEADER=_header(plan), PARAMS=params, KERNELS=text, ARRAYS="\n".join(arrays),
        MODE_NAMES=", ".join(f"[{m}] = {_lua_string(n)}" for m, n in sorted(MODE_NAMES.items())),
        CAUSE_TEXT=", ".join(f"[{c.code}] = {_lua_string(c.text)}" for c in CAUSES),
        CAUSE_SEVERITY=", ".join(f"[{c.code}] = {c.severity}" for c in CAUSES),
    )  # fmt: skip
    template = _blocks(
        _template(),
        {"ROUTE": isinstance(plan.reference, Route), "CONSTANT": not isinstance(plan.reference, Route),
         "PREDICT": plan.model is not None, "MAP": plan.response is not None},
    )  # fmt: skip
    missing = sorted(set(re.findall(r"@@(\w+)@@", template)) - set(filled))
    if missing:
        raise RuntimeError(f"template: no value for {', '.join(missing)}")
    out = re.sub(r"--@@(\w+)@@|@@(\w+)@@", lambda m: filled[m.group(1) or m.group(2)], template)
    if "@@" in out:
        raise RuntimeError("template: a placeholder was not filled")
    return out
