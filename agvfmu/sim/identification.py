"""Identification of a vehicle's response from a recorded excitation: setpoints in, a Response out.

``agvfmu identify`` (:mod:`agvfmu.mavlink.identify`) drives a vehicle through steps and
reversals of speed and yaw rate and records every setpoint it sent (:class:`SetpointSample`,
at its send time) and every pose the vehicle reported (:class:`PoseSample`: arrival, the
vehicle's own time stamp, position, heading, speed and yaw rate). :func:`identify_response`
fits a :class:`~agvfmu.core.Response` to that :class:`Recording`:

- The measurement time of each pose is its vehicle time stamp put on the local clock through
  the TIMESYNC offset; the **pose delay** is the arrival minus that time (median), the
  **pose rate** the poses per second of vehicle time.
- The response is fitted by simulating the core's own :class:`~agvfmu.core.RoverModel` on
  the recorded setpoints (at their send times) and comparing the model's speed and yaw rate
  with the measured ones at the measurement times, by least squares: first the speed channel
  (dead time, lag, acceleration limit, gain), then, on that speed, the yaw channel (dead time,
  lag, gain and, for a car-like vehicle, the speed below which its yaw rate falls and its
  tightest turn). Dead times are continuous (the model switches at the exact instants); each
  channel starts from a coarse grid over its dead time (and the car-like delivery) and is
  then refined locally (``scipy.optimize.least_squares``).
- The confidence is the standard error of each parameter from the Jacobian at the optimum
  (``s^2 (J^T J)^-1``, s the residual's standard deviation); the residuals are the channels'
  rms; the noise is the standard deviation of the speed and yaw-rate residuals and, for
  position and heading, of the pose-to-pose increments against the model's own motion
  (divided by sqrt 2: two independent errors in each increment), each from the median
  absolute deviation, so the few large residuals of a setpoint that acted a vehicle loop
  late do not count as noise (they are in the rms).

Nothing here re-states the model's equations: every prediction is a RoverModel run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..core import Response, RoverModel, Vehicle, wrap_angle
from ..core.response import compose_pose, relative_pose
from ..errors import AgvfmuError
from .vehiclefile import VehicleFile

__all__ = [
    "SetpointSample",
    "PoseSample",
    "Recording",
    "ModelTrace",
    "Identification",
    "IdentificationError",
    "simulate_recording",
    "identify_response",
    "SPEED_PARAMETERS",
    "YAW_PARAMETERS",
    "CAR_PARAMETERS",
]

SPEED_PARAMETERS = ("speed_dead_time", "speed_lag", "accel_max", "speed_gain", "speed_trim_time")
YAW_PARAMETERS = ("yaw_dead_time", "yaw_lag", "yaw_accel_max", "yaw_gain")
CAR_PARAMETERS = ("yaw_full_speed", "turn_radius_min")

_UNITS = {
    "speed_dead_time": "s", "speed_lag": "s", "accel_max": "m/s^2", "speed_gain": "", "speed_trim_time": "s",
    "yaw_dead_time": "s", "yaw_lag": "s", "yaw_accel_max": "rad/s^2", "yaw_gain": "", "yaw_full_speed": "m/s",
    "turn_radius_min": "m", "pose_delay": "s", "pose_rate": "Hz",
}  # fmt: skip

_ACCEL_NONE = 20.0  # m/s^2: an acceleration limit fitted at this bound does not limit (written as 0)
_YAW_ACCEL_NONE = 50.0  # rad/s^2: the same for the yaw channel's
_TRIM_NONE = 30.0  # s: a speed trim this slow (or slower) does not show (written as none)
_RATE_LAG_MAX = 0.2  # s: the reported speed / yaw rate may lag the pose by up to this (a filter, the EKF)
_RATE_WINDOW = 0.2  # s: pose increments over this window give the pose's own rates
_CLOCK_STEP = 0.05  # s: a step of the poses' delays this large is the vehicle's clock, not transport
_SETTLE = 1.5  # s after the last setpoint still fitted (the vehicle coming to rest)
_GRID_STEP = 5e-3  # s, the model's internal step on the coarse grids
_REFINE_STEP = 2e-3  # s, its step in the refinement (at most; the response written has the one asked)
_DEAD_TIMES = tuple(np.arange(0.0, 0.801, 0.025))  # s, the coarse grid of dead times
_INTERNAL_STEP = Response().internal_step  # s, the model's own
_NOT_REACHED = 0.95  # a car-like yaw_full_speed above this share of the top speed driven is not separable


class IdentificationError(AgvfmuError, ValueError):
    """The recording cannot be fitted (too few samples, no motion)."""


@dataclass(frozen=True)
class SetpointSample:
    """A setpoint as sent: local monotonic time (s), forward speed v (m/s), yaw rate omega (rad/s, CCW)."""

    time: float
    v: float
    omega: float


@dataclass(frozen=True)
class PoseSample:
    """A pose as the vehicle reported it.

    Attributes
    ----------
    arrival : float
        Local monotonic time its bytes were read, s.
    stamp_ms : int
        The vehicle's time of the measurement (``time_boot_ms``), ms.
    x, y, theta : float
        Pose in the tracker's frame: m east, m north, rad CCW from east.
    v : float
        Forward speed, m/s (the reported velocity along the heading).
    omega : float
        Yaw rate, rad/s CCW.
    """

    arrival: float
    stamp_ms: int
    x: float
    y: float
    theta: float
    v: float
    omega: float


@dataclass(frozen=True)
class Recording:
    """What an excitation recorded.

    Attributes
    ----------
    setpoints, poses : sequence
        In time order.
    clock_offset : float or None
        Local monotonic time (s) of the vehicle's time 0 (``local = stamp_ms / 1000 + offset``),
        from TIMESYNC; None when the vehicle did not answer (the pose delay is then taken as 0
        and is part of the fitted dead times).
    clock_uncertainty : float
        Half the round trip of the TIMESYNC exchange the offset comes from, s.
    car_like : bool
        The in-place turn of the probe gave no yaw rate: the vehicle steers like a car.
    space : float
        Side of the square around the start the excitation was bounded to, m.
    speed_max, yaw_rate_max : float
        The vehicle's own caps on the speed and yaw rate asked, m/s and rad/s (0 = not known):
        what it answered for WP_SPEED and ATC_STR_RAT_MAX; written into the response.
    """

    setpoints: Sequence[SetpointSample]
    poses: Sequence[PoseSample]
    clock_offset: float | None
    clock_uncertainty: float = 0.0
    car_like: bool = False
    space: float = 0.0
    speed_max: float = 0.0
    yaw_rate_max: float = 0.0

    @property
    def duration(self) -> float:
        """From the first setpoint to the last, s."""
        return self.setpoints[-1].time - self.setpoints[0].time if self.setpoints else 0.0

    def measured_at(self) -> np.ndarray:
        """Local monotonic time of each pose's measurement, s (its arrival without TIMESYNC)."""
        if self.clock_offset is None:
            return np.array([p.arrival for p in self.poses])
        # time_boot_ms is truncated to whole ms: the measurement lies half a ms later on average
        return np.array([(p.stamp_ms + 0.5) * 1e-3 + self.clock_offset for p in self.poses])


@dataclass(frozen=True)
class ModelTrace:
    """A RoverModel's speed (m/s), delivered yaw rate (rad/s) and pose (m, m, rad) at given times."""

    v: np.ndarray
    omega: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray


def simulate_recording(
    setpoints: Sequence[SetpointSample], response: Response, times: np.ndarray, start: float
) -> ModelTrace:
    """Run :class:`~agvfmu.core.RoverModel` on the setpoints (at their times) and sample it at ``times``.

    Parameters
    ----------
    setpoints : sequence of SetpointSample
        In time order.
    response : Response
    times : numpy.ndarray
        Increasing local times (s) at which to read the model.
    start : float
        The model's start (s): at rest at the origin, before the first setpoint and time.
    """
    n = len(times)
    v, omega, x, y, theta = (np.empty(n) for _ in range(5))
    model = RoverModel(0.0, 0.0, 0.0, response, t0=start)
    i, count = 0, len(setpoints)
    for k, t in enumerate(times):
        while i < count and setpoints[i].time <= t:
            sp = setpoints[i]
            model.command(sp.time, sp.v, sp.omega)
            i += 1
        model.advance(float(t))
        v[k], omega[k] = model.velocity
        x[k], y[k], theta[k] = model.pose
    return ModelTrace(v, omega, x, y, theta)


@dataclass(frozen=True)
class _ChannelFit:
    values: dict[str, float]
    errors: dict[str, float]
    rms: float
    samples: int


@dataclass(frozen=True)
class Identification:
    """What :func:`identify_response` found.

    Attributes
    ----------
    response : Response
        The fitted response (pose delay and rate included).
    standard_errors : dict of str to float
        One standard error per fitted parameter, in its unit: statistical only. When a setpoint
        acts within the vehicle's own control loop is not in it (a setpoint waits up to one
        loop period, 10 ms on the simulated rover, 20 ms on Rover's 50 Hz loop): that shifts
        the dead times by up to a period, the same for the whole run.
    speed_rms, yaw_rate_rms : float
        Rms of the speed (m/s) and yaw-rate (rad/s) residuals at the optimum.
    noise_position_std, noise_heading_std, noise_speed_std, noise_yaw_rate_std : float
        The measurements' noise (m, rad, m/s, rad/s), see the module's documentation.
    pose_delay_std : float
        Spread of the poses' delays, s.
    samples : int
        Poses fitted.
    setpoints : int
    duration : float
        The excitation's length, s.
    excursion : float
        Largest distance of a measured pose from the start along either side of the square, m.
    car_like : bool
    speed_report_lag, yaw_rate_report_lag : float
        How late the reported speed and yaw rate are against the pose's own motion, s (an
        estimator's or a gyro filter's delay; ArduPilot Rover SITL: about 0.02 s and 0.06 s). The
        channels are fitted at those instants, so the response is the pose's.
    notes : tuple of str
        What could not be measured and what was assumed instead.
    """

    response: Response
    standard_errors: dict[str, float]
    speed_rms: float
    yaw_rate_rms: float
    noise_position_std: float
    noise_heading_std: float
    noise_speed_std: float
    noise_yaw_rate_std: float
    pose_delay_std: float
    samples: int
    setpoints: int
    duration: float
    excursion: float
    car_like: bool
    speed_report_lag: float = 0.0
    yaw_rate_report_lag: float = 0.0
    notes: tuple[str, ...] = field(default_factory=tuple)

    def fit_section(self) -> dict[str, Any]:
        """The vehicle file's ``[fit]`` table: residuals, standard errors, noise, sizes, notes."""
        section: dict[str, Any] = {
            "speed_rms": self.speed_rms,
            "yaw_rate_rms": self.yaw_rate_rms,
            "noise_speed_std": self.noise_speed_std,
            "noise_yaw_rate_std": self.noise_yaw_rate_std,
            "pose_delay_std": self.pose_delay_std,
            "excitation_s": self.duration,
            "samples": self.samples,
            "setpoints": self.setpoints,
            "excursion_m": self.excursion,
            "car_like": self.car_like,
            "speed_report_lag": self.speed_report_lag,
            "yaw_rate_report_lag": self.yaw_rate_report_lag,
        }
        section.update({f"{name}_se": value for name, value in self.standard_errors.items()})
        if self.notes:
            section["notes"] = list(self.notes)
        return section

    def vehicle_file(self, name: str = "", source: str = "", vehicle: Vehicle | None = None) -> VehicleFile:
        """The vehicle file of this identification (:meth:`VehicleFile.from_response`)."""
        return VehicleFile.from_response(
            self.response,
            vehicle,
            noise_position_std=self.noise_position_std,
            noise_heading_std=self.noise_heading_std,
            fit=self.fit_section(),
            name=name,
            source=source,
        )

    def table(self) -> list[tuple[str, str, str]]:
        """(parameter, value, standard error) rows in the parameter's unit, for printing."""
        rows = []
        r = self.response
        names = SPEED_PARAMETERS + YAW_PARAMETERS + (CAR_PARAMETERS if self.car_like else ())
        for name in (*names, "pose_delay", "pose_rate"):
            unit = _UNITS[name]
            value = getattr(r, name)
            shown = (
                "none"
                if name in ("accel_max", "yaw_accel_max") and value == 0.0
                else f"{value:.4g} {unit}".strip()
            )
            se = self.standard_errors.get(name)
            rows.append((name, shown, "" if se is None else f"± {se:.2g} {unit}".strip()))
        rows.append(
            (
                "noise position / heading",
                f"{self.noise_position_std:.3g} m",
                f"{self.noise_heading_std:.3g} rad",
            )
        )
        rows.append(
            (
                "noise speed / yaw rate",
                f"{self.noise_speed_std:.3g} m/s",
                f"{self.noise_yaw_rate_std:.3g} rad/s",
            )
        )
        return rows


def identify_response(recording: Recording, internal_step: float = _INTERNAL_STEP) -> Identification:
    """Fit a vehicle's :class:`~agvfmu.core.Response` to a recorded excitation (see the module).

    Parameters
    ----------
    recording : Recording
    internal_step : float
        The model's internal step for the refinement (and the written response), s.

    Raises
    ------
    IdentificationError
        Fewer than 20 poses or 2 setpoints in the recording, or no motion in it.
    """
    setpoints = list(recording.setpoints)
    if len(setpoints) < 2 or len(recording.poses) < 20:
        raise IdentificationError(
            f"too little was recorded to fit a response ({len(setpoints)} setpoints, "
            f"{len(recording.poses)} poses)"
        )
    notes: list[str] = []
    measured = recording.measured_at()
    arrival = np.array([p.arrival for p in recording.poses])
    delays = arrival - measured
    pose_delay = max(0.0, float(np.median(delays)))
    if recording.clock_offset is None:
        notes.append("pose_delay not measured (no TIMESYNC answer): the dead times include it")
    step = _clock_step(arrival, measured)
    if step > _CLOCK_STEP:
        notes.append(
            f"the vehicle's clock fell {step:.2f} s behind during the excitation (a simulator that "
            "could not keep real time?): the dead times and the pose delay are not to be trusted"
        )
    stamps = np.array([p.stamp_ms for p in recording.poses], dtype=float) * 1e-3
    span = float(stamps[-1] - stamps[0])
    pose_rate = (len(stamps) - 1) / span if span > 0.0 else 0.0

    first, last = setpoints[0].time, setpoints[-1].time
    window = (measured >= first) & (measured <= last + _SETTLE)
    order = np.argsort(measured[window], kind="stable")
    times = measured[window][order]
    poses = [p for p, keep in zip(recording.poses, window, strict=True) if keep]
    poses = [poses[i] for i in order]
    v_meas = np.array([p.v for p in poses])
    w_meas = np.array([p.omega for p in poses])
    if len(times) < 20 or float(np.max(np.abs(v_meas))) < 1e-3:
        raise IdentificationError("the recording holds no motion to fit (the vehicle did not move)")
    # the reported speed and yaw rate may lag the pose the tracker uses (an estimator's, a
    # filtered gyro's delay): the speed channel is fitted to the reported speed at its own
    # instant (the speed the vehicle's controller holds; the pose's own displacement carries
    # the estimator's velocity bias, ArduPilot's EKF: a few cm/s along the heading), the yaw
    # channel to the pose's own heading change over short windows
    windows = _pose_windows(times, poses)
    speed_lag, yaw_lag = _report_lags(times, poses, windows)
    start = min(first, float(times[0]) - max(speed_lag, yaw_lag)) - 1e-3
    base = Response(internal_step=max(internal_step, _REFINE_STEP))
    speed_times = times - speed_lag

    def trace(response: Response) -> ModelTrace:
        return simulate_recording(setpoints, response, times, start)

    def speed_residual(response: Response) -> np.ndarray:
        return np.asarray(simulate_recording(setpoints, response, speed_times, start).v - v_meas, dtype=float)

    def yaw_residual(response: Response) -> np.ndarray:
        return np.asarray(windows.yaw_rate(trace(response)) - windows.pose_yaw_rate, dtype=float)

    top_speed = float(np.max(np.abs(v_meas)))
    speed = _fit_speed(base, speed_residual, top_speed)
    base = replace(base, **speed.values)
    yaw = _fit_yaw(base, yaw_residual, recording.car_like, top_speed, notes)
    values = {**speed.values, **yaw.values}
    for name, bound in (("accel_max", _ACCEL_NONE), ("yaw_accel_max", _YAW_ACCEL_NONE)):
        if values[name] == 0.0 or values[name] >= 0.9 * bound:
            values[name] = 0.0
            notes.append(f"{name}: not limiting in the excitation (written as none)")
    if values["speed_trim_time"] == 0.0:
        notes.append("speed_trim_time: no integral action of the speed controller shows (written as none)")
    response = replace(
        base, **values, pose_delay=pose_delay, pose_rate=pose_rate, internal_step=internal_step,
        speed_max=recording.speed_max, yaw_rate_max=recording.yaw_rate_max,
    )  # fmt: skip

    final = trace(response)
    dv, dw = speed_residual(response), windows.yaw_rate(final) - windows.pose_yaw_rate
    reported = (dv, simulate_recording(setpoints, response, times - yaw_lag, start).omega - w_meas)
    position_std, heading_std = _increment_noise(poses, final)
    excursion = _excursion(recording.poses)
    return Identification(
        response=response,
        standard_errors={**speed.errors, **yaw.errors},
        speed_rms=float(np.sqrt(np.mean(dv**2))),
        yaw_rate_rms=float(np.sqrt(np.mean(dw**2))),
        noise_position_std=position_std,
        noise_heading_std=heading_std,
        noise_speed_std=_robust_std(reported[0]),
        noise_yaw_rate_std=_robust_std(reported[1]),
        pose_delay_std=float(np.std(delays)),
        samples=len(times),
        setpoints=len(setpoints),
        duration=recording.duration,
        excursion=excursion,
        car_like=recording.car_like,
        speed_report_lag=speed_lag,
        yaw_rate_report_lag=yaw_lag,
        notes=tuple(notes),
    )


# -- the two channels ----------------------------------------------------------------------


def _fit_speed(base: Response, residual: Callable[[Response], np.ndarray], top_speed: float) -> _ChannelFit:
    coarse = replace(base, internal_step=max(base.internal_step, _GRID_STEP))
    starts = [
        {"speed_dead_time": d, "speed_lag": 0.1, "accel_max": a, "speed_gain": 1.0, "speed_trim_time": trim}
        for d in _DEAD_TIMES
        for a in (0.5 * top_speed, 2.0 * top_speed, 8.0 * top_speed)
        for trim in (0.0, 3.0)
    ]
    best = min(starts, key=lambda s: _cost(residual, replace(coarse, **s)))
    starts = [
        {**best, "speed_lag": lag, "speed_trim_time": trim, "speed_gain": gain}
        for lag in (0.1, 0.3)
        for trim in (0.0, 1.0, 4.0)
        for gain in (0.8, 1.0, 1.2)
    ]
    best = min(starts, key=lambda s: _cost(residual, replace(coarse, **s)))
    lower = {
        "speed_dead_time": 0.0,
        "speed_lag": 0.0,
        "accel_max": 0.05,
        "speed_gain": 0.05,
        "speed_trim_time": 0.0,
    }
    upper = {
        "speed_dead_time": 2.0, "speed_lag": 3.0, "accel_max": _ACCEL_NONE, "speed_gain": 5.0,
        "speed_trim_time": _TRIM_NONE,
    }  # fmt: skip
    # from the best start, and from it with a trim (a slow vehicle's short steps hide one)
    fits = [_refine(base, SPEED_PARAMETERS, best, lower, upper, residual)]
    if best["speed_trim_time"] == 0.0:
        fits.append(_refine(base, SPEED_PARAMETERS, {**best, "speed_trim_time": 3.0}, lower, upper, residual))
    fit = min(fits, key=lambda f: f.rms)
    trim = fit.values["speed_trim_time"]
    if 0.0 < trim < 0.9 * _TRIM_NONE:
        return _unlimited(fit, base, SPEED_PARAMETERS, "accel_max", _ACCEL_NONE, lower, upper, residual)
    # no trim, or one too slow to show: the channel without it
    free = SPEED_PARAMETERS[:-1]
    base = replace(base, speed_trim_time=0.0)
    fit = _refine(base, free, fit.values, lower, upper, residual)
    fit = _ChannelFit({**fit.values, "speed_trim_time": 0.0}, fit.errors, fit.rms, fit.samples)
    return _unlimited(fit, base, free, "accel_max", _ACCEL_NONE, lower, upper, residual)


def _unlimited(
    fit: _ChannelFit,
    base: Response,
    names: Sequence[str],
    name: str,
    bound: float,
    lower: dict[str, float],
    upper: dict[str, float],
    residual: Callable[[Response], np.ndarray],
) -> _ChannelFit:
    """``fit``, or where its limit ``name`` came out at ``bound`` (it does not limit), the channel
    refitted with no limit at all (0): the limit is written as none, and a finite one still ramps a
    step's setpoint (50 rad/s^2: 20 ms for 1 rad/s), which the dead time would otherwise lose."""
    if fit.values[name] < 0.9 * bound:
        return fit
    free = tuple(n for n in names if n != name)
    refit = _refine(replace(base, **{name: 0.0}), free, fit.values, lower, upper, residual)
    errors = {n: e for n, e in {**fit.errors, **refit.errors}.items() if n != name}  # fixed: not fitted
    return _ChannelFit({**fit.values, **refit.values, name: 0.0}, errors, refit.rms, refit.samples)


def _fit_yaw(
    base: Response,
    residual: Callable[[Response], np.ndarray],
    car_like: bool,
    top_speed: float,
    notes: list[str],
) -> _ChannelFit:
    coarse = replace(base, internal_step=max(base.internal_step, _GRID_STEP))
    lower = {
        "yaw_dead_time": 0.0,
        "yaw_lag": 0.0,
        "yaw_accel_max": 0.05,
        "yaw_gain": 0.05,
        "yaw_full_speed": 0.01,
        "turn_radius_min": 0.0,
    }
    upper = {
        "yaw_dead_time": 2.0,
        "yaw_lag": 3.0,
        "yaw_accel_max": _YAW_ACCEL_NONE,
        "yaw_gain": 5.0,
        "yaw_full_speed": 20.0,
        "turn_radius_min": 50.0,
    }
    fulls = (0.5, 1.0, 2.0, 4.0) if car_like else (0.0,)
    # the dead time (and the car-like delivery) first, with and without a limit on the yaw
    # acceleration; then the limit's size about the best of them
    starts = [
        {
            "yaw_dead_time": d,
            "yaw_lag": 0.03,
            "yaw_accel_max": a,
            "yaw_gain": 1.0,
            "yaw_full_speed": f * top_speed,
        }
        for d in _DEAD_TIMES
        for f in fulls
        for a in (2.0, _YAW_ACCEL_NONE)
    ]
    best = min(starts, key=lambda s: _cost(residual, replace(coarse, **s)))
    starts = [
        {**best, "yaw_dead_time": max(0.0, best["yaw_dead_time"] + dd), "yaw_accel_max": a}
        for dd in (-0.025, 0.0, 0.025)
        for a in (0.5, 1.0, 2.0, 4.0, 8.0, _YAW_ACCEL_NONE)
    ]
    best = min(starts, key=lambda s: _cost(residual, replace(coarse, **s)))
    if not car_like:
        del best["yaw_full_speed"]
        fit = _refine(base, YAW_PARAMETERS, best, lower, upper, residual)
        return _unlimited(fit, base, YAW_PARAMETERS, "yaw_accel_max", _YAW_ACCEL_NONE, lower, upper, residual)
    names: tuple[str, ...] = (*YAW_PARAMETERS, "yaw_full_speed")
    fit = _unlimited(
        _refine(base, names, best, lower, upper, residual),
        base, names, "yaw_accel_max", _YAW_ACCEL_NONE, lower, upper, residual,
    )  # fmt: skip
    if fit.values["yaw_accel_max"] == 0.0:  # no limit: it stays out of what follows
        base, names = replace(base, yaw_accel_max=0.0), tuple(n for n in names if n != "yaw_accel_max")
    if fit.values["yaw_full_speed"] >= _NOT_REACHED * top_speed:
        # below yaw_full_speed only yaw_gain / yaw_full_speed shows: take the full-speed gain as 1
        notes.append(
            f"yaw_gain fixed at 1: the excitation's top speed ({top_speed:.2g} m/s) is below "
            "yaw_full_speed, where only their ratio shows"
        )
        start = {
            **fit.values,
            "yaw_gain": 1.0,
            "yaw_full_speed": fit.values["yaw_full_speed"] / fit.values["yaw_gain"],
        }
        fixed = replace(base, yaw_gain=1.0)
        free = tuple(n for n in names if n != "yaw_gain")
        fit = _refine(fixed, free, start, lower, upper, residual)
        fit = _ChannelFit({**start, **fit.values, "yaw_gain": 1.0}, fit.errors, fit.rms, fit.samples)
    return _fit_turn_radius(replace(base, **fit.values), fit, lower, upper, residual, notes)


def _fit_turn_radius(
    base: Response,
    fit: _ChannelFit,
    lower: dict[str, float],
    upper: dict[str, float],
    residual: Callable[[Response], np.ndarray],
    notes: list[str],
) -> _ChannelFit:
    """A turning-radius limit, kept only where it explains the record better than none.

    A turn at the limit also looks like a lower delivery (a higher ``yaw_full_speed``): the
    radius is searched with the delivery free about the fitted one, then both are refined.
    """
    free = _cost(residual, base)
    full = base.yaw_full_speed
    coarse = replace(base, internal_step=max(base.internal_step, _GRID_STEP))
    candidates = [
        {"turn_radius_min": float(r), "yaw_full_speed": full * f}
        for r in np.geomspace(0.05, 10.0, 24)
        for f in (0.5, 0.7, 1.0)
    ]
    costs = [_cost(residual, replace(coarse, **c)) for c in candidates]
    best = int(np.argmin(costs))
    if costs[best] > 0.9 * _cost(residual, coarse):
        notes.append("turn_radius_min: no turn of the excitation reached a limit (written as none)")
        return _ChannelFit({**fit.values, "turn_radius_min": 0.0}, fit.errors, fit.rms, fit.samples)
    names = (*fit.errors, "turn_radius_min")
    start = {**fit.values, **candidates[best]}
    refined = _refine(base, names, start, lower, upper, residual)
    if refined.rms**2 * refined.samples > 0.9 * free:
        notes.append("turn_radius_min: no turn of the excitation reached a limit (written as none)")
        return _ChannelFit({**fit.values, "turn_radius_min": 0.0}, fit.errors, fit.rms, fit.samples)
    return _ChannelFit({**fit.values, **refined.values}, refined.errors, refined.rms, refined.samples)


# -- least squares ---------------------------------------------------------------------------


def _cost(residual: Callable[[Response], np.ndarray], response: Response) -> float:
    r = residual(response)
    return float(r @ r)


def _refine(
    base: Response,
    names: Sequence[str],
    start: dict[str, float],
    lower: dict[str, float],
    upper: dict[str, float],
    residual: Callable[[Response], np.ndarray],
) -> _ChannelFit:
    """Local least squares over ``names`` from ``start``; the standard errors from the Jacobian."""
    lo = np.array([lower[n] for n in names])
    hi = np.array([upper[n] for n in names])
    x0 = np.clip(np.array([start[n] for n in names]), lo, hi)

    def f(x: np.ndarray) -> np.ndarray:
        return residual(replace(base, **dict(zip(names, map(float, x), strict=True))))

    x, fun, jac = least_squares(f, x0, lo, hi, np.maximum(np.abs(x0), 0.05))
    n, p = fun.size, len(names)
    cost = float(fun @ fun)
    s2 = cost / max(1, n - p)
    covariance = s2 * np.linalg.pinv(jac.T @ jac)
    errors = {name: float(math.sqrt(max(0.0, covariance[i, i]))) for i, name in enumerate(names)}
    values = dict(zip(names, map(float, x), strict=True))
    return _ChannelFit(values, errors, float(math.sqrt(cost / n)), n)


def least_squares(
    f: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    scale: np.ndarray,
    diff_step: float = 1e-3,
    max_iterations: int = 40,
    tolerance: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise ``|f(x)|^2`` within ``lower <= x <= upper`` from ``x0``: Levenberg-Marquardt, numpy only.

    The Jacobian is a forward difference of step ``diff_step * max(|x|, scale)`` (backward at an
    upper bound); each step solves ``(J'J + lambda diag(J'J)) dx = -J'r`` over the parameters
    not held at a bound by the gradient, the damping ``lambda`` shrinking after a step that
    lowers the cost and growing until one does. It ends when a step lowers the cost by less
    than ``tolerance`` of it, moves no parameter by more than ``tolerance`` of its scale, or
    after ``max_iterations`` Jacobians. Returns the optimum, the residual there and the
    Jacobian there (for the standard errors).
    """
    x = np.clip(np.asarray(x0, dtype=float), lower, upper)
    r = f(x)
    cost = float(r @ r)
    damping = 1e-3
    jac = _jacobian(f, x, r, lower, upper, scale, diff_step)
    for _ in range(max_iterations):
        gradient = jac.T @ r
        free = ~(((x <= lower) & (gradient > 0.0)) | ((x >= upper) & (gradient < 0.0)))
        if not free.any():
            break
        normal = jac[:, free].T @ jac[:, free]
        diagonal = np.maximum(np.diag(normal), 1e-12 * max(1.0, float(np.max(np.diag(normal)))))
        improved, gain, moved = False, 0.0, 0.0
        while damping < 1e10:
            step = np.zeros_like(x)
            try:
                step[free] = np.linalg.solve(normal + damping * np.diag(diagonal), -gradient[free])
            except np.linalg.LinAlgError:
                damping *= 10.0
                continue
            trial = np.clip(x + step, lower, upper)
            r_trial = f(trial)
            cost_trial = float(r_trial @ r_trial)
            if cost_trial < cost:
                moved = np.max(np.abs(trial - x) / scale)
                gain = cost - cost_trial
                x, r, cost = trial, r_trial, cost_trial
                damping = max(damping / 3.0, 1e-9)
                improved = True
                break
            damping *= 4.0
        if not improved:
            break
        jac = _jacobian(f, x, r, lower, upper, scale, diff_step)
        if gain <= tolerance * cost or moved <= tolerance:
            break
    return x, r, jac


def _jacobian(
    f: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    r: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    scale: np.ndarray,
    diff_step: float,
) -> np.ndarray:
    jac = np.empty((r.size, x.size))
    for i in range(x.size):
        h = diff_step * max(abs(float(x[i])), float(scale[i]))
        if x[i] + h > upper[i]:
            h = -h
        shifted = x.copy()
        shifted[i] += h
        jac[:, i] = (f(shifted) - r) / h
    return jac


# -- the reported rates against the pose ------------------------------------------------------


@dataclass(frozen=True)
class _PoseWindows:
    """Pairs of poses about :data:`_RATE_WINDOW` s apart and the pose's own rates over each.

    ``pose_speed`` is the displacement along the first pose's heading over the window's time
    (m/s), ``pose_yaw_rate`` the heading change over it (rad/s): what the pose shows of the
    vehicle's speed and yaw rate. :meth:`speed` and :meth:`yaw_rate` are the same of a model.
    """

    first: np.ndarray
    last: np.ndarray
    span: np.ndarray
    pose_speed: np.ndarray
    pose_yaw_rate: np.ndarray

    def speed(self, model: ModelTrace) -> np.ndarray:
        j, k = self.first, self.last
        ahead = relative_pose(
            (model.x[j], model.y[j], model.theta[j]), (model.x[k], model.y[k], model.theta[k]), np.cos, np.sin
        )[0]
        return np.asarray(ahead / self.span, dtype=float)

    def yaw_rate(self, model: ModelTrace) -> np.ndarray:
        return np.asarray((model.theta[self.last] - model.theta[self.first]) / self.span, dtype=float)


def _pose_windows(times: np.ndarray, poses: Sequence[PoseSample]) -> _PoseWindows:
    period = float(np.median(np.diff(times))) if times.size > 1 else 0.0
    n = max(1, int(round(_RATE_WINDOW / period))) if period > 0.0 else 1
    n = min(n, max(1, times.size // 4))
    j, k = np.arange(times.size - n), np.arange(n, times.size)
    span = times[k] - times[j]
    keep = span > 0.0
    j, k, span = j[keep], k[keep], span[keep]
    x, y = np.array([p.x for p in poses]), np.array([p.y for p in poses])
    theta = np.unwrap(np.array([p.theta for p in poses]))
    ahead = relative_pose((x[j], y[j], theta[j]), (x[k], y[k], theta[k]), np.cos, np.sin)[0]
    return _PoseWindows(j, k, span, ahead / span, (theta[k] - theta[j]) / span)


def _report_lags(
    times: np.ndarray, poses: Sequence[PoseSample], windows: _PoseWindows
) -> tuple[float, float]:
    """How late (s) the reported speed and yaw rate are against the pose's own motion.

    Over each window, the reported speed and yaw rate integrated over the window moved later
    by a lag are compared with the pose's displacement and heading change; the lag of least
    squares in 0 to :data:`_RATE_LAG_MAX` s (a 5 ms grid, then the vertex of a parabola). No
    lag where the pose did not move.
    """
    j, k, span = windows.first, windows.last, windows.span
    if j.size < 5:
        return 0.0, 0.0
    reported = (np.array([p.v for p in poses]), np.array([p.omega for p in poses]))
    lags = []
    for pose_rate, rate in zip((windows.pose_speed, windows.pose_yaw_rate), reported, strict=True):
        if float(np.max(np.abs(pose_rate))) < 1e-3:
            lags.append(0.0)
            continue
        integral = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(times))))

        def misfit(lag: float, pose_rate: np.ndarray = pose_rate, integral: np.ndarray = integral) -> float:
            moved = np.interp(times[k] + lag, times, integral) - np.interp(times[j] + lag, times, integral)
            return float(np.sum((moved / span - pose_rate) ** 2))

        grid = np.arange(0.0, _RATE_LAG_MAX + 1e-9, 0.005)
        costs = np.array([misfit(float(g)) for g in grid])
        i = int(np.argmin(costs))
        lag = float(grid[i])
        if 0 < i < grid.size - 1:
            c0, c1, c2 = costs[i - 1], costs[i], costs[i + 1]
            curvature = c0 - 2.0 * c1 + c2
            if curvature > 0.0:
                lag += 0.5 * 0.005 * (c0 - c2) / curvature
        lags.append(max(0.0, lag))
    return lags[0], lags[1]


def _clock_step(arrival: np.ndarray, measured: np.ndarray) -> float:
    """How far (s) the poses' delays rose from the excitation's first fifth to its last: a step of the
    vehicle's own clock against ours (SITL stalled by a loaded machine falls behind and stays so)."""
    delays = arrival - measured
    if delays.size < 10:
        return 0.0
    fifth = max(2, delays.size // 5)
    return float(np.percentile(delays[-fifth:], 10) - np.percentile(delays[:fifth], 10))


# -- noise and extent --------------------------------------------------------------------------


def _increment_noise(poses: Sequence[PoseSample], model: ModelTrace) -> tuple[float, float]:
    """Position (m) and heading (rad) noise: each pose against the last one moved as the model moved."""
    ex, ey, eh = [], [], []
    for k in range(1, len(poses)):
        prev, now = poses[k - 1], poses[k]
        motion = relative_pose(
            (float(model.x[k - 1]), float(model.y[k - 1]), float(model.theta[k - 1])),
            (float(model.x[k]), float(model.y[k]), float(model.theta[k])),
        )
        x, y, theta = compose_pose((prev.x, prev.y, prev.theta), motion)
        ex.append(now.x - x)
        ey.append(now.y - y)
        eh.append(wrap_angle(now.theta - theta))
    if not ex:
        return 0.0, 0.0
    position = (
        math.hypot(_robust_std(np.array(ex)), _robust_std(np.array(ey))) / 2.0
    )  # sqrt(mean of 2) / sqrt 2
    return position, _robust_std(np.array(eh)) / math.sqrt(2.0)


def _robust_std(values: np.ndarray) -> float:
    """The standard deviation of Gaussian noise under ``values``, from their median absolute deviation.

    A few large residuals (a setpoint that acted one vehicle loop later than the others, a late
    pose) say nothing of the measurements' noise and would dominate a plain standard deviation.
    """
    if values.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def _excursion(poses: Sequence[PoseSample]) -> float:
    """The largest offset (m) of a pose from the first, along the first pose's heading or across it."""
    if not poses:
        return 0.0
    origin = (poses[0].x, poses[0].y, poses[0].theta)
    return float(max(max(abs(d) for d in relative_pose(origin, (p.x, p.y, p.theta))[:2]) for p in poses))
