"""The gateway's flight log: one CSV row per control tick (and one for the final stop)."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import IO, Any

from ..core import ReferenceSample, TrackerOutput, wrap_angle
from ..sim.simulation import COLUMNS
from .ardupilot import Setpoint
from .frames import Pose

__all__ = ["LOG_COLUMNS", "FlightLog", "heading_error"]

LOG_COLUMNS = COLUMNS + (
    "dv_ref", "domega_ref", "v_sp", "yaw_rate_sp", "pose_age", "state", "wall_time",
    "x_law", "y_law", "theta_law", "lead",
    "time_pose", "x_ref_pose", "y_ref_pose", "theta_ref_pose", "error_pose", "theta_error_pose",
)  # fmt: skip
"""The ``--log`` CSV: the core's columns (``time`` is the reference's time, s), the reference's
rates (so the law can be re-evaluated from the file), the setpoint sent (forward speed m/s,
MAVLink yaw_rate rad/s clockwise; nan when none was), the pose's age (s), the state and the
monotonic clock (s); then the pose the law was given (the predicted one with a vehicle file, else
the measured ``x, y, theta`` again) and ``lead``, s from the measured pose's instant to the one the
law's pose and reference stand for (0 without prediction). ``x_e, y_e, theta_e`` are the law's
errors; the measured pose's own reference is the one logged at ``time - lead``."""

_NAN = math.nan
_NO_POSE = Pose(_NAN, _NAN, _NAN)
_NO_SAMPLE = ReferenceSample(_NAN, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN)
_NO_OUTPUT = TrackerOutput(_NAN, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN, False)


def heading_error(theta: float, theta_ref: float) -> float:
    """theta - theta_ref wrapped to (-pi, pi] (rad), nan when either is not finite: the log's
    ``theta_error_pose`` (the onboard log's reader writes it the same way)."""
    difference = theta - theta_ref
    return wrap_angle(difference) if math.isfinite(difference) else _NAN


class FlightLog:
    """A CSV of :data:`LOG_COLUMNS` at ``path``, or nothing when ``path`` is None.

    Numbers are written with ``repr`` (they read back exactly). Use as a context manager.
    """

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._file: IO[str] | None = None
        self._writer: Any = None

    def __enter__(self) -> FlightLog:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("w", newline="", encoding="utf-8", buffering=1)
            self._writer = csv.writer(self._file)
            self._writer.writerow(LOG_COLUMNS)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = self._writer = None

    def write(
        self,
        now: float,
        state: str,
        pose: Pose | None,
        pose_age: float,
        reference_time: float | None = None,
        sample: ReferenceSample | None = None,
        output: TrackerOutput | None = None,
        setpoint: Setpoint | None = None,
        law_pose: Pose | None = None,
        lead: float = 0.0,
        pose_reference: ReferenceSample | None = None,
    ) -> None:
        """One row: monotonic ``now`` (s), the state, the pose and its age (s), and what the tick did.

        ``reference_time``, ``sample`` and ``output`` are those of a tracking tick (nan
        otherwise); ``setpoint`` what was sent (nan when nothing was); ``law_pose`` the pose the
        law was given (default: ``pose``) and ``lead`` how far ahead of the pose it stands (s).
        ``pose_reference`` is the reference at the measured pose's own instant (reference time
        ``reference_time - lead``; default: ``sample`` when ``lead`` is 0, else nan), and the
        measured pose's errors against it are written beside it.
        """
        if self._writer is None:
            return
        p = pose or _NO_POSE
        q = law_pose or p
        ref = sample or _NO_SAMPLE
        out = output or _NO_OUTPUT
        v_sp, yaw_rate_sp = (setpoint.v, setpoint.yaw_rate) if setpoint is not None else (_NAN, _NAN)
        t = reference_time if reference_time is not None and sample is not None else _NAN
        numbers = (
            t, ref.x, ref.y, ref.theta, ref.v, ref.omega, p.x, p.y, p.theta,
            out.x_e, out.y_e, out.theta_e, out.v_cmd, out.omega_cmd, out.omega_left, out.omega_right,
            float(out.saturated), _NAN, _NAN,  # the vehicle's own v, omega are not in its pose
            ref.dv, ref.domega, v_sp, yaw_rate_sp, pose_age,
        )  # fmt: skip
        law = (q.x, q.y, q.theta, lead if sample is not None else _NAN)
        own = pose_reference if pose_reference is not None else (sample if lead == 0.0 else None)
        if own is not None and sample is not None:
            error = math.hypot(p.x - own.x, p.y - own.y)
            heading = heading_error(p.theta, own.theta)
            at_pose = (t - lead, own.x, own.y, own.theta, error, heading)
        else:
            at_pose = (_NAN,) * 6
        self._writer.writerow(
            [repr(float(v)) for v in numbers]
            + [state, repr(now)]
            + [repr(float(v)) for v in (*law, *at_pose)]
        )
