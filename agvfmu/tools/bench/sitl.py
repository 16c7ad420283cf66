"""ArduPilot Rover SITL as a bench: boot it, step-test it with plain MAVLink, and run the field cases on it.

SITL (software in the loop: the real ArduRover firmware over a simulated vehicle) is not part of
the project: it is found through the environment variable :data:`SITL_ENV` (``.ci/run`` sets it
to ``../shared/ardupilot-sitl`` when that folder exists). :func:`sitl_vehicle` boots one
instance in a folder of its own on loopback ports no other instance holds (a lock file per
instance number, so parallel processes never share one), at a high speed-up while the estimator
settles (about 40 s of simulated time before arming is possible), then sets ``SIM_SPEEDUP`` to
the speed-up asked for, and stops it on exit whatever happened. The tests marked ``sitl`` use it
through ``tests/helpers/sitl.py``.

:func:`step_test` drives a SITL vehicle in GUIDED through a list of :class:`Step` (speed and yaw
rate held for a time) with plain SET_POSITION_TARGET_LOCAL_NED setpoints and records every
setpoint and pose as an identification :class:`~agvfmu.sim.identification.Recording` (with the
TIMESYNC clock offset), plus the autopilot's parameters that shape its response
(:data:`RESPONSE_PARAMETERS`). :func:`step_figures` measures each step of it: dead time to 10 %,
the 10-90 % rise, the steepest slope (an acceleration limit shows as a constant one), the value
held at the end against the value asked (the delivery). ``python -m agvfmu.tools.bench.sitl
steps`` prints them for both frames; ``identify`` and ``field`` run ``agvfmu identify`` and
``agvfmu gateway`` against SITL (:func:`main`). Nothing here passes or fails.
"""

from __future__ import annotations

import fcntl
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ...mavlink.ardupilot import GUIDED, Setpoint, command_long
from ...mavlink.frames import omega_from_yawspeed, pose_from_ned, speed_from_ned_velocity, yaw_rate_from_omega
from ...mavlink.link import Link, mavlink
from ...sim.identification import PoseSample, Recording, SetpointSample

__all__ = [
    "SITL_ENV",
    "SKIP_REASON",
    "Sitl",
    "sitl_folder",
    "sitl_vehicle",
    "set_param",
    "read_params",
    "RESPONSE_PARAMETERS",
    "Step",
    "StepRecording",
    "StepFigures",
    "step_test",
    "step_figures",
    "SPEED_STEPS",
    "YAW_STEPS_IN_PLACE",
    "YAW_STEPS_DRIVING",
    "proposed_excitation",
    "GatewayRun",
    "run_gateway",
    "run_identify",
]

SITL_ENV = "AGVFMU_SITL"
"""Environment variable naming the ardupilot-sitl folder (with its ``sitl`` launcher)."""

SKIP_REASON = (
    f"ArduPilot Rover SITL not found: set {SITL_ENV} to the ardupilot-sitl folder "
    "(.ci/run does when ../shared/ardupilot-sitl exists)"
)

RESPONSE_PARAMETERS = (
    "ATC_STR_ACC_MAX", "ATC_STR_RAT_MAX", "ATC_STR_RAT_FF", "ATC_STR_RAT_P", "ATC_STR_RAT_I",
    "ATC_STR_RAT_IMAX", "ATC_STR_RAT_FLTE", "ATC_STR_RAT_FLTT", "ATC_TURN_MAX_G",
    "ATC_ACCEL_MAX", "ATC_DECEL_MAX", "ATC_SPEED_P", "ATC_SPEED_I", "ATC_SPEED_FF", "ATC_SPEED_FLTE",
    "ATC_STOP_SPEED", "ATC_BRAKE", "CRUISE_SPEED", "CRUISE_THROTTLE", "WP_SPEED", "TURN_RADIUS",
    "MOT_SLEWRATE", "SCHED_LOOP_RATE", "GUID_TIMEOUT",
)  # fmt: skip
"""The parameters of Rover's speed and turn-rate controllers (AR_AttitudeControl) and of GUIDED
that shape how a setpoint becomes motion."""

_LOCKS = Path(os.environ.get("TMPDIR", "/tmp"))
_INSTANCES = 40
_BOOT_SPEEDUP = 10.0
_READY_TIMEOUT = 60.0  # wall s for the estimator to settle at the boot speed-up
_GCS = (245, 190)  # our MAVLink ids (a ground station)


def sitl_folder() -> Path | None:
    """The ardupilot-sitl folder named by :data:`SITL_ENV`, if it holds the launcher."""
    value = os.environ.get(SITL_ENV, "")
    if not value:
        return None
    folder = Path(value)
    return folder if (folder / "sitl").is_file() and (folder / "ardurover").is_file() else None


@dataclass(frozen=True)
class Sitl:
    """A running SITL: its model, instance, speed-up, work folder and two TCP ports (SERIAL0, SERIAL1)."""

    model: str
    instance: int
    speedup: float
    workdir: Path
    port0: int
    port1: int

    @property
    def url(self) -> str:
        """SERIAL0, for the program under test."""
        return f"tcp:127.0.0.1:{self.port0}"

    @property
    def url1(self) -> str:
        """SERIAL1, a second client (a ground station, a test's observer)."""
        return f"tcp:127.0.0.1:{self.port1}"


@contextmanager
def _instance_lock() -> Iterator[int]:
    """An instance number no other process holds (its lock file kept until the end)."""
    for instance in range(_INSTANCES):
        handle = open(_LOCKS / f"agvfmu-sitl-{instance}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield instance
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f"all {_INSTANCES} SITL instance numbers are taken")


def _param_name(msg: object) -> str:
    name = msg.param_id  # type: ignore[attr-defined]
    return (name.decode(errors="replace") if isinstance(name, bytes) else str(name)).rstrip("\x00")


def set_param(link: Link, name: str, value: float, timeout: float = 10.0) -> None:
    """Set one parameter and wait until the vehicle's PARAM_VALUE says it holds ``value``."""
    deadline = time.monotonic() + timeout
    sent = -1.0
    while time.monotonic() < deadline:
        if time.monotonic() - sent > 1.0:
            link.send(
                mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
            )
            sent = time.monotonic()
        if link.wait(0.1):
            for item in link.receive():
                msg = item.message
                if msg.get_type() == "PARAM_VALUE" and _param_name(msg) == name:
                    if abs(msg.param_value - value) <= 1e-6 * max(1.0, abs(value)):
                        return
    raise RuntimeError(f"SITL did not take {name} = {value}")


def read_params(link: Link, names: Sequence[str], timeout: float = 5.0) -> dict[str, float]:
    """The values of ``names`` (those the vehicle has; a name it does not know is left out)."""
    found: dict[str, float] = {}
    deadline = time.monotonic() + timeout
    asked = -1.0
    while time.monotonic() < deadline and len(found) < len(names):
        if time.monotonic() - asked > 1.0:
            for name in names:
                if name not in found:
                    link.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
            asked = time.monotonic()
        if link.wait(0.1):
            for item in link.receive():
                msg = item.message
                if msg.get_type() == "PARAM_VALUE" and _param_name(msg) in names:
                    found[_param_name(msg)] = float(msg.param_value)
    return {name: found[name] for name in names if name in found}


def _wait_ready(link: Link, timeout: float) -> None:
    """Until SYS_STATUS says the pre-arm checks pass (the estimator has settled)."""
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    deadline = time.monotonic() + timeout
    asked = -1.0
    while time.monotonic() < deadline:
        if time.monotonic() - asked > 1.0:  # a ground station's heartbeat, and SYS_STATUS at 5 Hz
            link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            link.send(
                command_long(
                    (1, 1), mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYS_STATUS, 200000
                )
            )
            asked = time.monotonic()
        if link.wait(0.2):
            for item in link.receive():
                msg = item.message
                if msg.get_type() == "SYS_STATUS" and msg.onboard_control_sensors_health & prearm:
                    return
    raise RuntimeError(f"SITL's pre-arm checks did not pass within {timeout:g} s")


@contextmanager
def sitl_vehicle(
    workdir: Path,
    model: str = "rover-skid",
    speedup: float = 1.0,
    params: Sequence[Path] = (),
    scripts: Sequence[Path] = (),
    ready: bool = True,
) -> Iterator[Sitl]:
    """A fresh SITL (wiped EEPROM) in ``workdir``; ready to arm on entry when ``ready``.

    It boots at :data:`_BOOT_SPEEDUP` and runs at ``speedup`` once ready (an onboard script runs
    in simulated time; a companion computer's program in real time wants ``speedup = 1``).
    """
    folder = sitl_folder()
    if folder is None:
        raise RuntimeError(SKIP_REASON)
    with _instance_lock() as instance:
        boot = max(speedup, _BOOT_SPEEDUP) if ready else speedup
        command = [str(folder / "sitl"), "start", str(workdir), "--model", model, "--instance", str(instance)]
        command += ["--speedup", f"{boot:g}", "--wipe"]
        for p in params:
            command += ["--param", str(p)]
        for s in scripts:
            command += ["--script", str(s)]
        started = subprocess.run(command, capture_output=True, text=True, timeout=90)
        if started.returncode != 0:
            raise RuntimeError(f"sitl start failed: {started.stderr.strip() or started.stdout.strip()}")
        sitl = Sitl(model, instance, speedup, Path(workdir), 5760 + 10 * instance, 5762 + 10 * instance)
        try:
            if ready:
                with Link(sitl.url1, *_GCS) as link:
                    _wait_ready(link, _READY_TIMEOUT)
                    if boot != speedup:
                        set_param(link, "SIM_SPEEDUP", speedup)
            yield sitl
        finally:
            subprocess.run([str(folder / "sitl"), "stop", str(workdir)], capture_output=True, timeout=30)


# -- step tests ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Step:
    """Hold forward speed ``v`` (m/s) and yaw rate ``omega`` (rad/s, CCW) for ``duration`` s."""

    duration: float
    v: float
    omega: float


SPEED_STEPS = (
    Step(1.0, 0.0, 0.0), Step(4.0, 0.5, 0.0), Step(3.0, 0.0, 0.0), Step(4.0, 1.0, 0.0), Step(3.0, 0.0, 0.0),
    Step(3.0, 0.2, 0.0), Step(3.0, 0.5, 0.0), Step(3.0, 0.0, 0.0),
)  # fmt: skip
"""Speed steps from rest (0.5 and 1 m/s, long enough to settle), a small one and one up from it."""

YAW_STEPS_IN_PLACE = (
    Step(1.0, 0.0, 0.0), Step(3.0, 0.0, 1.0), Step(2.0, 0.0, 0.0), Step(3.0, 0.0, 0.5), Step(3.0, 0.0, -0.5),
    Step(2.0, 0.0, 0.0), Step(3.0, 0.0, 2.0), Step(2.0, 0.0, 0.0),
)  # fmt: skip
"""Yaw-rate steps in place (1, 0.5, a reversal to -0.5, 2 rad/s past the default ATC_STR_RAT_MAX)."""

YAW_STEPS_DRIVING = (
    Step(1.0, 0.0, 0.0), Step(3.0, 0.5, 0.0), Step(3.0, 0.5, 0.4), Step(2.0, 0.5, 0.0), Step(3.0, 0.5, -0.4),
    Step(2.0, 0.5, 0.0), Step(3.0, 0.5, 1.0), Step(2.0, 0.5, 0.0), Step(2.0, 0.0, 0.0),
)  # fmt: skip
"""Yaw-rate steps at 0.5 m/s (0.4 rad/s is a 1.25 m turn; 1 rad/s a 0.5 m one, past a 0.9 m car's)."""


@dataclass(frozen=True)
class StepRecording:
    """A step test: the steps driven, the recording (setpoints, poses, clock offset), the parameters read."""

    steps: tuple[Step, ...]
    starts: tuple[float, ...]
    recording: Recording
    params: dict[str, float]
    model: str = ""


def _ack(link: Link, command: int, timeout: float) -> int | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if link.wait(0.05):
            for item in link.receive():
                msg = item.message
                if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    return int(msg.result)
    return None


def _guided_and_armed(link: Link, timeout: float = 30.0) -> None:
    """GUIDED, then armed (retried: arming is refused until the estimator is ready)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        link.send(command_long((1, 1), mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED))
        if _ack(link, mavlink.MAV_CMD_DO_SET_MODE, 1.0) == mavlink.MAV_RESULT_ACCEPTED:
            break
    while time.monotonic() < deadline:
        link.send(command_long((1, 1), mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        if _ack(link, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_ACCEPTED:
            return
        time.sleep(0.5)
    raise RuntimeError("SITL could not be put in GUIDED and armed")


def step_test(
    url: str,
    steps: Sequence[Step],
    pose_rate: float = 40.0,
    setpoint_rate: float = 50.0,
    model: str = "",
    params: Sequence[str] = RESPONSE_PARAMETERS,
) -> StepRecording:
    """Drive ``steps`` on the SITL vehicle at ``url`` in GUIDED (armed here) and record it.

    Setpoints repeat at ``setpoint_rate`` Hz, each step also sent at its own instant; poses are
    LOCAL_POSITION_NED + ATTITUDE of one ``time_boot_ms`` at ``pose_rate`` Hz, their forward
    speed the NED velocity along the heading, their yaw rate ATTITUDE's yawspeed. The clock
    offset is TIMESYNC's shortest round trip. Ends with zero setpoints and disarmed.
    """
    with Link(url, *_GCS) as link:
        link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        interval = int(1e6 / pose_rate)
        for message in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
            link.send(command_long((1, 1), mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message, interval))
            _ack(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 1.0)
        values = read_params(link, params)
        _guided_and_armed(link)
        offset, uncertainty = _timesync(link)  # now: SITL's clock may have fallen behind while arming
        setpoints: list[SetpointSample] = []
        poses: list[PoseSample] = []
        pending: dict[int, dict[str, object]] = {}
        vel = (0.0, 0.0)
        yawspeed = 0.0

        def take(deadline: float) -> None:
            nonlocal vel, yawspeed
            if not link.wait(max(0.0, deadline - time.monotonic())):
                return
            for item in link.receive():
                msg = item.message
                kind = msg.get_type()
                if kind not in ("LOCAL_POSITION_NED", "ATTITUDE") or msg.get_srcSystem() != 1:
                    continue
                entry = pending.setdefault(int(msg.time_boot_ms), {})
                entry[kind] = msg
                entry["arrival"] = item.arrival
                if "LOCAL_POSITION_NED" in entry and "ATTITUDE" in entry:
                    pos, att = entry["LOCAL_POSITION_NED"], entry["ATTITUDE"]
                    pose = pose_from_ned(pos.x, pos.y, att.yaw)  # type: ignore[attr-defined]
                    v = speed_from_ned_velocity(pos.vx, pos.vy, pose.theta)  # type: ignore[attr-defined]
                    w = omega_from_yawspeed(att.yawspeed)  # type: ignore[attr-defined]
                    poses.append(
                        PoseSample(
                            float(entry["arrival"]), int(msg.time_boot_ms), pose.x, pose.y, pose.theta, v, w
                        )  # type: ignore[arg-type]
                    )
                    del pending[int(msg.time_boot_ms)]
                    for stale in [k for k in pending if k < int(msg.time_boot_ms)]:
                        del pending[stale]

        def send(v: float, omega: float) -> None:
            now = time.monotonic()
            link.send(Setpoint(v, yaw_rate_from_omega(omega)).message(int(now * 1000.0), (1, 1)))
            setpoints.append(SetpointSample(now, v, omega))

        period = 1.0 / setpoint_rate
        starts = []
        begin = time.monotonic() + 0.2
        take(begin)
        heartbeat = begin
        for step in steps:
            starts.append(begin)
            end = begin + step.duration
            send(step.v, step.omega)
            k = 1
            while True:
                now = time.monotonic()
                if now >= end:
                    break
                if now >= heartbeat:
                    link.send(
                        link.mav.heartbeat_encode(
                            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                        )
                    )
                    heartbeat += 1.0
                due = begin + k * period
                if now >= due:
                    send(step.v, step.omega)
                    k += 1
                    continue
                take(min(due, end))
            begin = end
        for _ in range(3):
            send(0.0, 0.0)
            take(time.monotonic() + 0.05)
        link.send(command_long((1, 1), mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196))
        _ack(link, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    recording = Recording(setpoints, poses, offset, uncertainty)
    return StepRecording(tuple(steps), tuple(starts), recording, values, model)


def _timesync(link: Link, count: int = 10) -> tuple[float | None, float]:
    """(local monotonic s of the vehicle's time 0, half the shortest round trip s) from TIMESYNC."""
    sent: dict[int, float] = {}
    answers: list[tuple[float, float, int]] = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and len(answers) < count:
        stamp = time.monotonic_ns()
        sent[stamp] = time.monotonic()
        link.send(link.mav.timesync_encode(0, stamp))
        until = time.monotonic() + 0.05
        while time.monotonic() < until:
            if link.wait(until - time.monotonic()):
                for item in link.receive():
                    msg = item.message
                    if msg.get_type() == "TIMESYNC" and msg.tc1 != 0 and int(msg.ts1) in sent:
                        answers.append((sent[int(msg.ts1)], item.arrival, int(msg.tc1)))
    if not answers:
        return None, 0.0
    s, r, ns = min(answers, key=lambda a: a[1] - a[0])
    return 0.5 * (s + r) - ns * 1e-9, 0.5 * (r - s)


def proposed_excitation(
    speed: float, yaw_rate: float, car_like: bool, yaw_rate_max: float = 0.0
) -> tuple[Step, ...]:
    """An excitation for ``agvfmu identify`` that Rover's controllers settle in (a proposal).

    What the SITL step tests showed identify's own excitation lacks: speed steps long enough
    for the speed controller's integral to settle (2.5 s; ATC_SPEED_I's overshoot decays over
    1-5 s, so 1.2 s steps bias the gain), yaw steps of two sizes (half and full), held long
    enough for a ramp at ATC_STR_ACC_MAX (about 2.1 rad/s^2) to end, and for a car a
    turning-radius probe: ``yaw_rate_max`` (ATC_STR_RAT_MAX; else twice ``yaw_rate``) held 2 s
    at ``speed``, past its tightest turn. Forward then the same path in reverse, so it ends
    near the start; the in-place probe and its reversal first when the vehicle turns in place.
    """
    v, w = speed, yaw_rate
    top = yaw_rate_max if yaw_rate_max > 0.0 else 2.0 * w
    probe = (Step(0.5, 0.0, 0.0), Step(1.2, 0.0, w))
    in_place = () if car_like else (Step(1.2, 0.0, -w), Step(0.8, 0.0, 0.0), Step(1.0, 0.0, 0.5 * w))
    steps = (
        Step(0.8, 0.0, 0.0),
        Step(2.5, v, 0.0),
        Step(1.5, 0.0, 0.0),
        Step(2.5, -v, 0.0),
        Step(1.5, 0.0, 0.0),
    )
    forward: tuple[Step, ...] = (
        Step(0.5, 0.5 * v, 0.0), Step(1.0, 0.5 * v, 0.5 * w), Step(1.0, 0.5 * v, -0.5 * w),
        Step(0.4, v, 0.0), Step(0.8, v, w), Step(0.8, v, -w),
    )  # fmt: skip
    if car_like:
        forward += (Step(2.0, v, top), Step(0.6, v, 0.0))
    back = tuple(Step(s.duration, -s.v, -s.omega) for s in reversed(forward))
    return (*probe, *in_place, *steps, *forward, Step(0.8, 0.0, 0.0), *back, Step(1.0, 0.0, 0.0))


# -- step figures ------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepFigures:
    """One step of one channel, as measured (s, the channel's unit and its unit per s).

    ``before`` and ``asked`` are the setpoint before and during the step; ``held`` the mean
    measured value over the step's last ``tail`` s; ``dead_time`` from the step's setpoint to
    the measured value's first 10 % of the change; ``rise`` from 10 % to 90 %; ``slope`` the
    steepest change (a median over 0.1 s), ``overshoot`` the largest excursion past ``held``
    as a share of the change.
    """

    channel: str
    start: float
    before: float
    asked: float
    speed: float
    held: float
    dead_time: float
    rise: float
    slope: float
    overshoot: float
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def delivery(self) -> float:
        change = self.asked - self.before
        return (self.held - self.before) / change if change else math.nan


def step_figures(test: StepRecording, tail: float = 0.5) -> list[StepFigures]:
    """The figures of every step of ``test`` that changes a channel (see :class:`StepFigures`)."""
    rec = test.recording
    t = rec.measured_at()
    v = np.array([p.v for p in rec.poses])
    w = np.array([p.omega for p in rec.poses])
    out: list[StepFigures] = []
    for i, step in enumerate(test.steps):
        if i == 0:
            continue
        prev = test.steps[i - 1]
        start = test.starts[i]
        end = start + step.duration
        for channel, before, asked, series in (
            ("speed", prev.v, step.v, v),
            ("yaw", prev.omega, step.omega, w),
        ):
            if asked == before:
                continue
            window = (t >= start) & (t <= end)
            ts, ys = t[window] - start, series[window]
            if ts.size < 5:
                continue
            settled = ts >= step.duration - tail
            held = float(np.mean(ys[settled])) if settled.any() else math.nan
            origin = (
                float(np.mean(series[(t >= start - 0.2) & (t <= start)]))
                if np.any((t >= start - 0.2) & (t <= start))
                else float(ys[0])
            )
            change = held - origin
            frac = (ys - origin) / change if change else np.zeros_like(ys)
            dead = _crossing(ts, frac, 0.1)
            rise = _crossing(ts, frac, 0.9) - dead
            dt = np.diff(ts)
            slopes = np.diff(ys) / np.where(dt > 0, dt, np.nan)
            n = max(1, int(round(0.1 / max(float(np.median(dt)), 1e-3))))
            smooth = np.array([np.nanmedian(slopes[k : k + n]) for k in range(max(1, slopes.size - n + 1))])
            slope = float(np.nanmax(np.abs(smooth))) if smooth.size else math.nan
            beyond = (ys - held) * np.sign(change) if change else np.zeros_like(ys)
            overshoot = float(max(0.0, np.max(beyond)) / abs(change)) if change else math.nan
            speed = float(np.mean(v[window][settled])) if settled.any() else math.nan
            out.append(StepFigures(channel, start, before, asked, speed, held, dead, rise, slope, overshoot))
    return out


def _crossing(t: np.ndarray, fraction: np.ndarray, level: float) -> float:
    above = np.nonzero(fraction >= level)[0]
    if above.size == 0:
        return math.nan
    k = int(above[0])
    if k == 0:
        return float(t[0])
    f0, f1 = fraction[k - 1], fraction[k]
    return float(t[k - 1] + (level - f0) / (f1 - f0) * (t[k] - t[k - 1]))


# -- the gateway and identify on SITL --------------------------------------------------------


@dataclass(frozen=True)
class GatewayRun:
    """``agvfmu gateway`` against SITL: its exit status and reason, and the measured errors (m).

    ``max_error`` and ``rms_error`` are the position errors of the measured poses against the
    reference at each pose's own instant (:func:`~.field.true_errors`), after ``settle`` s of
    reference time.
    """

    trajectory: str
    gains: str
    model: str
    returncode: int
    reason: str
    settle: float
    max_error: float = math.nan
    rms_error: float = math.nan
    rows: int = 0
    log: Path | None = None
    stderr: str = ""
    pose_age_max: float = math.nan
    pauses: int = 0

    @property
    def disturbed(self) -> bool:
        """SITL fell behind real time (a loaded machine): a pose older than 0.3 s, or tracking paused."""
        return self.pauses > 0 or self.pose_age_max > 0.3


def run_gateway(
    sitl: Sitl,
    trajectory: str,
    duration: float,
    settle: float,
    log: Path,
    options: Sequence[str] = (),
    gains: str = "default",
    timeout_margin: float = 90.0,
) -> GatewayRun:
    """Run ``agvfmu gateway --arm`` on ``sitl``'s SERIAL0 along ``trajectory`` (real time) and measure it."""
    from .field import read_log, true_errors

    command = [
        sys.executable, "-m", "agvfmu", "gateway", "--connect", sitl.url, "--trajectory", trajectory,
        "--duration", f"{duration:g}", "--arm", "--log", str(log), *options,
    ]  # fmt: skip
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=duration + timeout_margin,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    reason = ""
    for text in (done.stdout + done.stderr).splitlines():
        if "gateway finished:" in text or text.startswith("error:"):
            reason = text.split("gateway finished:")[-1].strip()
    run = GatewayRun(
        trajectory, gains, sitl.model, done.returncode, reason, settle, log=log, stderr=done.stderr
    )
    if not log.exists():
        return run
    columns = read_log(log)
    if not columns or not np.any(columns["state"] == "tracking"):
        return run
    tracking = columns["state"] == "tracking"
    engaged = np.nonzero(tracking)[0]
    span = slice(int(engaged[0]), int(engaged[-1]) + 1)
    paused = int(np.count_nonzero(~tracking[span]))  # rows between the first and last tracking ones
    run = replace(run, pose_age_max=float(np.max(columns["pose_age"][span])), pauses=paused)
    when, error = true_errors(columns)
    after = error[when > settle]
    if not after.size:
        return run
    return replace(
        run, max_error=float(after.max()), rms_error=float(np.sqrt(np.mean(after**2))), rows=int(after.size)
    )


def run_identify(sitl: Sitl, out: Path, options: Sequence[str] = ()) -> subprocess.CompletedProcess[str]:
    """``agvfmu identify --arm`` on ``sitl``'s SERIAL0, writing the vehicle file ``out``."""
    return subprocess.run(
        [sys.executable, "-m", "agvfmu", "identify", "--connect", sitl.url, "--arm", "--out", str(out),
         *options],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip


# -- the command line ---------------------------------------------------------------------------

ROUTE = "warehouse-route"
CIRCLE = "paper-circle"
CAR_ROUTE = "route v=0.4: line 4; arc 1.5 90; line 2; arc 1.5 -90; line 2"
"""The route the issue asks of the car (its arcs wider than its 0.9 m turning circle)."""

_STEP_SETS = {"speed": SPEED_STEPS, "in-place": YAW_STEPS_IN_PLACE, "driving": YAW_STEPS_DRIVING}


def _print_steps(model: str, name: str, test: StepRecording) -> None:
    print(
        f"\n{model}, {name} steps "
        f"({len(test.recording.poses)} poses, {len(test.recording.setpoints)} setpoints)"
    )
    print(f"{'channel':8} {'asked':>13} {'speed':>6} {'held':>7} {'deliv':>6} {'dead s':>7} {'rise s':>7} "
          f"{'slope':>6} {'over %':>7}")  # fmt: skip
    for f in step_figures(test):
        print(
            f"{f.channel:8} {f.before:+.2f} -> {f.asked:+.2f} {f.speed:6.2f} {f.held:+7.3f} "
            f"{f.delivery:6.3f} "
            f"{f.dead_time:7.3f} {f.rise:7.3f} {f.slope:6.2f} {100 * f.overshoot:7.1f}"
        )


def _steps(models: Sequence[str], folder: Path) -> None:
    for model in models:
        for name, steps in _STEP_SETS.items():
            if model == "rover" and name == "in-place":
                continue
            with sitl_vehicle(folder / f"{model}-{name}", model=model) as vehicle:
                test = step_test(vehicle.url, steps, model=model)
            if name == "speed":
                print(f"\n{model} parameters: " + ", ".join(f"{k} {v:g}" for k, v in test.params.items()))
            _print_steps(model, name, test)


def tune_for(vehicle: Path, trajectory: str, folder: Path, budget: int) -> Path:
    """``agvfmu tune`` of ``trajectory`` (and the circle with it for the route) for a vehicle file."""
    from ...paths import models_dir

    scenario = str(models_dir() / f"{trajectory}.toml") if not trajectory.startswith("route") else None
    out = folder / f"tuned-{vehicle.stem}"
    args = [scenario or str(models_dir() / f"{ROUTE}.toml")]
    if scenario and trajectory == ROUTE:
        args += ["--also", CIRCLE]
    done = subprocess.run(
        [sys.executable, "-m", "agvfmu", "tune", *args, "--convergence-weight", "10", "--vehicle",
         str(vehicle), "--predict", "--budget", str(budget), "--serial", "--out", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    if done.returncode != 0:
        raise RuntimeError(f"agvfmu tune failed: {done.stderr.strip()[-500:]}")
    (tuned,) = out.glob("*-tuned.toml")
    return tuned


def _identify(vehicle: Sitl, out: Path, proposed: bool, options: Sequence[str]) -> bool:
    """A vehicle file for ``vehicle`` at ``out``: ``agvfmu identify`` as it is, or identify's fit on
    :func:`proposed_excitation` driven here; either way with the vehicle's WP_SPEED and
    ATC_STR_RAT_MAX as its caps (what the driver is to record). False when it failed."""
    import dataclasses

    from ...sim.identification import identify_response
    from ...sim.vehiclefile import load_vehicle, write_vehicle

    with Link(vehicle.url1, *_GCS) as link:
        caps = read_params(link, ("WP_SPEED", "ATC_STR_RAT_MAX"))
    speed_max, yaw_rate_max = caps.get("WP_SPEED", 0.0), math.radians(caps.get("ATC_STR_RAT_MAX", 0.0))
    if proposed:
        car = vehicle.model == "rover"
        test = step_test(
            vehicle.url, proposed_excitation(0.5, 1.0, car, yaw_rate_max), 40.0, 20.0, vehicle.model
        )
        recording = dataclasses.replace(test.recording, car_like=car, space=4.0)
        _save(recording, out.with_suffix(".recording.json"))
        found = identify_response(recording)
        for row in found.table():
            print("  ", *row)
        print("  ", "; ".join(found.notes))
        written = found.vehicle_file(
            vehicle.model, "agvfmu.tools.bench.sitl: identify's fit, proposed excitation"
        )
    else:
        done = run_identify(vehicle, out, options)
        print(done.stdout[-2500:])
        if done.returncode != 0:
            print(done.stderr[-1500:])
            return False
        written = load_vehicle(out)
    response = dataclasses.replace(written.response, speed_max=speed_max, yaw_rate_max=yaw_rate_max)
    write_vehicle(out, dataclasses.replace(written, response=response))
    return True


def _save(recording: Recording, path: Path) -> None:
    """The recording as JSON (setpoints, poses, clock offset), to fit again later."""
    import json

    data = {
        "setpoints": [[s.time, s.v, s.omega] for s in recording.setpoints],
        "poses": [[p.arrival, p.stamp_ms, p.x, p.y, p.theta, p.v, p.omega] for p in recording.poses],
        "clock_offset": recording.clock_offset,
        "clock_uncertainty": recording.clock_uncertainty,
        "car_like": recording.car_like,
    }
    path.write_text(json.dumps(data))


def _trusted(vehicle_file: Path) -> bool:
    """The vehicle file's fit says nothing of the vehicle's clock falling behind."""
    from ...sim.vehiclefile import load_vehicle

    vehicle = load_vehicle(vehicle_file)
    notes = vehicle.fit.get("notes", [])
    # on loopback a pose is a few ms old: more is SITL's clock behind ours since TIMESYNC
    return not any("clock fell" in str(note) for note in notes) and vehicle.response.pose_delay < 0.05


def _field(
    models: Sequence[str],
    folder: Path,
    budget: int,
    proposed: bool,
    options: Sequence[str],
    given: Sequence[Path] = (),
) -> None:
    for i, model in enumerate(models):
        with sitl_vehicle(folder / f"field-{model}", model=model) as vehicle:
            out = folder / f"{model}-identified.toml"
            if i < len(given):
                out = given[i]
            else:
                for attempt in range(3):  # SITL on a loaded machine can fall behind real time: again
                    if _identify(vehicle, out, proposed, options) and _trusted(out):
                        break
                    print(f"identify attempt {attempt + 1} not to be trusted (SITL fell behind real time)")
                else:
                    continue
            tuned = tune_for(out, ROUTE, folder, budget)
            if model == "rover":
                trajectories = [(CAR_ROUTE, 30.0, 8.0), (ROUTE, 34.0, 8.0)]
            else:
                trajectories = [(ROUTE, 34.0, 8.0), (CIRCLE, 26.0, 15.0)]
            for trajectory, duration, settle in trajectories:
                for gains, gateway in (
                    ("default", ()),
                    ("identify + prediction", ("--vehicle", str(out))),
                    ("identify + tune + prediction", ("--vehicle", str(out), "--gains", str(tuned))),
                ):
                    log = folder / f"{model}-{abs(hash((trajectory, gains))) % 10**6}.csv"
                    for _ in range(3):  # a run SITL fell behind in says nothing of the tracking: again
                        run = run_gateway(vehicle, trajectory, duration, settle, log, gateway, gains)
                        if not run.disturbed:
                            break
                        print(f"  (disturbed: pose age {run.pose_age_max:.2f} s, {run.pauses} paused ticks)")
                    print(f"{model:10} {trajectory[:34]:34} {gains:30} max {100 * run.max_error:6.2f} cm "
                          f"rms {100 * run.rms_error:6.2f} cm  {run.reason or run.returncode}  "
                          f"(load {os.getloadavg()[0]:.1f})", flush=True)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agvfmu.tools.bench.sitl steps|field [--model M]... [--keep DIR]``: print the figures."""
    import argparse
    import tempfile

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("steps", "field"))
    parser.add_argument("--model", action="append", choices=("rover-skid", "rover"), help="default: both")
    parser.add_argument("--keep", type=Path, help="keep the SITL folders, logs and vehicle files here")
    parser.add_argument("--budget", type=int, default=160, help="agvfmu tune's budget (field)")
    parser.add_argument("--identify", default="", help="more agvfmu identify options (field), one string")
    parser.add_argument(
        "--vehicle",
        action="append",
        type=Path,
        default=[],
        help="a vehicle file per --model: no identify (field)",
    )
    parser.add_argument(
        "--proposed",
        action="store_true",
        help="identify's fit on the proposed excitation, driven here (field)",
    )
    args = parser.parse_args(argv)
    if sitl_folder() is None:
        print(SKIP_REASON)
        return 2
    models = args.model or ["rover-skid", "rover"]
    with tempfile.TemporaryDirectory(prefix="agvfmu-sitl-") as scratch:
        folder = args.keep or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        if args.what == "steps":
            _steps(models, folder)
        else:
            _field(models, folder, args.budget, args.proposed, args.identify.split(), args.vehicle)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
