"""Field tracking: the gateway against simulated rovers of different responses, over loopback TCP.

Run: ``python -m agvfmu.tools.bench.field [--quick] [--jobs N]``. Prints a table (trajectory x
vehicle response x gain set: max and rms position error after convergence, peak setpoints, how
the run ended); passes or fails nothing.

Each case is two real processes, ``agvfmu simrover`` and ``agvfmu gateway``, joined by a TCP
socket on 127.0.0.1, in real time, as a user would run them; several cases run at once. The
position error is the vehicle's, not the law's: the pose the vehicle reported (noise-free
here, so its true pose) against the reference at that pose's instant, read back from the
gateway's flight log (``--log``), so a prediction cannot flatter itself.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ...core import Response
from ...paths import models_dir
from ...sim.vehiclefile import VehicleFile, write_vehicle

__all__ = [
    "FieldCase",
    "FieldOutcome",
    "start_rover",
    "run_case",
    "run_cases",
    "true_errors",
    "FAMILY",
    "vehicle_file",
    "rover_options",
    "tune_for",
    "main",
]

_BOUND = re.compile(r"bound to 127\.0\.0\.1:(\d+)")


@dataclass(frozen=True)
class FieldCase:
    """One run: a simulated rover (its ``agvfmu simrover`` options) and a gateway run against it.

    Attributes
    ----------
    name : str
        The vehicle response's name, for the table.
    trajectory : str
        The gateway's ``--trajectory``.
    duration : float
        Reference time tracked, s.
    settle : float
        Errors are measured after this reference time, s.
    rover : tuple of str
        ``agvfmu simrover`` options (the response), besides the connection.
    gateway : tuple of str
        ``agvfmu gateway`` options (gains, vehicle file, prediction), besides connection, trajectory,
        duration, --arm and --log.
    gains : str
        The gain set's name, for the table.
    """

    name: str
    trajectory: str
    duration: float
    settle: float
    rover: tuple[str, ...] = ()
    gateway: tuple[str, ...] = ()
    gains: str = "default"


@dataclass
class FieldOutcome:
    """What a case did: the gateway's exit status and reason, and the measured errors (m)."""

    case: FieldCase
    returncode: int
    reason: str
    max_error: float = math.nan
    rms_error: float = math.nan
    peak_speed: float = math.nan
    peak_yaw_rate: float = math.nan
    rows: int = 0
    stderr: str = ""
    log: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def diverged(self) -> bool:
        return self.returncode != 0 or not math.isfinite(self.max_error)


def read_log(path: Path) -> dict[str, np.ndarray]:
    """The gateway's ``--log`` CSV as columns (``state`` as strings, the rest as floats)."""
    with path.open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    if not rows:
        return {}
    columns = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "state"}
    columns["state"] = np.array([r["state"] for r in rows])
    return columns


def true_errors(log: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Reference time and position error of the measured pose (not the predicted one) per tracking row.

    The log's own ``time_pose`` and ``error_pose`` when every tracking row has them; else the
    law's reference stands ``lead`` s after the measured pose (0 without prediction) and the
    reference at the measured pose's own instant is interpolated from the logged samples.
    """
    tracking = log["state"] == "tracking"
    if "error_pose" in log and np.all(np.isfinite(log["error_pose"][tracking])):
        return log["time_pose"][tracking], log["error_pose"][tracking]  # the gateway logged them
    t = log["time"][tracking]
    lead = log["lead"][tracking] if "lead" in log else np.zeros_like(t)
    when = t - lead
    x_ref = np.interp(when, t, log["x_ref"][tracking])
    y_ref = np.interp(when, t, log["y_ref"][tracking])
    return when, np.hypot(log["x"][tracking] - x_ref, log["y"][tracking] - y_ref)


def _command(*args: str) -> list[str]:
    return [sys.executable, "-m", "agvfmu", *args]


@contextlib.contextmanager
def start_rover(options: Sequence[str]) -> Iterator[int]:
    """``agvfmu simrover`` with these options on a free loopback TCP port: yields the port, stops it after."""
    rover = subprocess.Popen(
        _command("simrover", "--connect", "tcpin:127.0.0.1:0", "--ready-delay", "0.5", *options),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert rover.stdout is not None
        line = rover.stdout.readline()
        bound = _BOUND.search(line)
        if bound is None:
            rover.kill()
            _, err = rover.communicate(timeout=10)
            raise RuntimeError(f"simrover did not start: {line.strip()} {err.strip()}")
        yield int(bound.group(1))
    finally:
        rover.terminate()
        try:
            rover.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            rover.kill()


def run_case(case: FieldCase, workdir: Path, timeout_margin: float = 40.0) -> FieldOutcome:
    """Run one case: start the rover, wait for its port, run the gateway to its end, read the log."""
    log_path = workdir / f"{case.name}-{case.gains}-{abs(hash(case)) % 10**8}.csv".replace(" ", "_")
    try:
        with start_rover(case.rover) as port:
            gateway = subprocess.run(
                _command(
                    "gateway",
                    "--connect",
                    f"tcp:127.0.0.1:{port}",
                    "--trajectory",
                    case.trajectory,
                    "--duration",
                    f"{case.duration:g}",
                    "--arm",
                    "--log",
                    str(log_path),
                    *case.gateway,
                ),  # fmt: skip
                capture_output=True,
                text=True,
                timeout=case.duration + timeout_margin,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
    except RuntimeError as error:
        return FieldOutcome(case, -1, str(error))
    reason = ""
    for text in (gateway.stdout + gateway.stderr).splitlines():
        if "gateway finished:" in text or text.startswith("error:"):
            reason = text.split("gateway finished:")[-1].strip()
    outcome = FieldOutcome(case, gateway.returncode, reason, stderr=gateway.stderr)
    if not log_path.exists():
        return outcome
    log = read_log(log_path)
    outcome.log = log
    if not log or not np.any(log["state"] == "tracking"):
        return outcome
    when, error = true_errors(log)
    after = error[when > case.settle]
    outcome.rows = int(after.size)
    if after.size:
        outcome.max_error = float(after.max())
        outcome.rms_error = float(np.sqrt(np.mean(after**2)))
    sent = np.isfinite(log["v_sp"])
    outcome.peak_speed = float(np.abs(log["v_sp"][sent]).max()) if sent.any() else 0.0
    outcome.peak_yaw_rate = float(np.abs(log["yaw_rate_sp"][sent]).max()) if sent.any() else 0.0
    return outcome


def run_cases(cases: Sequence[FieldCase], workdir: Path | None = None, jobs: int = 4) -> list[FieldOutcome]:
    """Run cases, ``jobs`` at a time, in order of the result."""
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(workdir or scratch)
        with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
            return list(pool.map(lambda case: run_case(case, folder), cases))


_R = Response
S8 = _R(speed_dead_time=0.25, speed_lag=0.1, accel_max=1.0, yaw_dead_time=0.1, yaw_lag=0.03)
"""DESIGN section 8's skid steer (models/vehicles/skid-steer-s8.toml): the simrover's SKID_STEER
until it took SITL's measured response (issue 17); the field family keeps it."""
CAR_S8 = replace(S8, yaw_full_speed=1.0, turn_radius_min=0.5)
"""The car-like frame the field family was measured with (models/vehicles/car-like-s8.toml)."""
FAMILY: dict[str, Response] = {
    "skid (DESIGN §8)": S8,
    "ideal": _R(),
    "slow 0.35 s, lag 0.3 s": _R(speed_dead_time=0.35, yaw_dead_time=0.35, speed_lag=0.3, yaw_lag=0.3),
    "0.35 s, 0.5 m/s^2": _R(speed_dead_time=0.35, yaw_dead_time=0.2, accel_max=0.5),
    "lag 0.3 s, 2 m/s^2": _R(
        speed_dead_time=0.1, yaw_dead_time=0.05, speed_lag=0.3, yaw_lag=0.2, accel_max=2.0
    ),
    "yaw slower than speed": _R(speed_dead_time=0.1, yaw_dead_time=0.3, yaw_lag=0.1),
    "0.9 speed, 0.8 yaw": replace(S8, speed_gain=0.9, yaw_gain=0.8),
    "ackermann": CAR_S8,
}
"""The field family: vehicle responses within dead times 0-0.35 s, lags 0-0.3 s and 0.5-2 m/s^2,
with unequal channels, under-delivery and the car-like frame among them (fixed here: the
simrover's own frames are SITL's since issue 17, measured by :mod:`.sitl`)."""


def vehicle_file(response: Response, folder: Path, name: str) -> Path:
    """A vehicle file holding ``response`` (the truth of a simulated rover), in ``folder``."""
    path = folder / (re.sub(r"[^A-Za-z0-9._-]+", "_", name) + ".toml")
    return write_vehicle(path, VehicleFile.from_response(response, name=name, source="agvfmu bench field"))


def rover_options(response: Response, folder: Path, name: str) -> tuple[str, ...]:
    """``agvfmu simrover`` options that simulate ``response``."""
    return ("--vehicle", str(vehicle_file(response, folder, name)))


def tune_for(vehicle: Path, predict: bool, folder: Path, budget: int) -> Path:
    """``agvfmu tune`` of the route and the circle for a vehicle file (prediction on or off): the result."""
    out = folder / f"{vehicle.stem}-{'predict' if predict else 'plain'}"
    done = subprocess.run(
        _command(
            "tune",
            str(models_dir() / "warehouse-route.toml"),
            "--also",
            "paper-circle",
            "--convergence-weight",
            "10",
            "--vehicle",
            str(vehicle),
            "--predict" if predict else "--no-predict",
            "--budget",
            str(budget),
            "--serial",
            "--out",
            str(out),
        ),  # fmt: skip
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"agvfmu tune failed for {vehicle.name}: {done.stderr.strip()[-500:]}")
    (tuned,) = out.glob("*-tuned.toml")
    return tuned


def _format(outcomes: Sequence[FieldOutcome]) -> str:
    header = (
        f"{'trajectory':<16} {'vehicle':<24} {'gains':<18} {'max cm':>7} {'rms cm':>7} "
        f"{'|v| m/s':>7} {'|yaw| r/s':>9}  end"
    )
    lines = [header, "-" * len(header)]
    for o in outcomes:
        c = o.case
        lines.append(
            f"{c.trajectory:<16} {c.name:<24} {c.gains:<18} {o.max_error * 100:7.2f} "
            f"{o.rms_error * 100:7.2f} {o.peak_speed:7.2f} {o.peak_yaw_rate:9.2f}  {o.reason or o.returncode}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="every member of the family (default: three)")
    parser.add_argument("--jobs", type=int, default=4, help="cases at once (each is two processes)")
    parser.add_argument("--budget", type=int, default=160, help="agvfmu tune's budget per tuned gain set")
    args = parser.parse_args(argv)
    names = list(FAMILY) if args.all else ["skid (DESIGN §8)", "slow 0.35 s, lag 0.3 s", "ackermann"]
    trajectories = [("paper-circle", 26.0, 14.0), ("warehouse-route", 34.0, 8.0)]
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        cases = []
        for name in names:
            vehicle = vehicle_file(FAMILY[name], folder, name)
            plain, predicted = (tune_for(vehicle, predict, folder, args.budget) for predict in (False, True))
            gain_sets = {
                "paper": ("--gains", str(models_dir() / "paper-circle.toml")),
                "default": (),
                "tuned": ("--gains", str(plain), "--vehicle", str(vehicle), "--no-predict"),
                "tuned + prediction": ("--gains", str(predicted), "--vehicle", str(vehicle), "--predict"),
            }
            cases += [
                FieldCase(name, trajectory, duration, settle, ("--vehicle", str(vehicle)), gateway, gains)
                for trajectory, duration, settle in trajectories
                for gains, gateway in gain_sets.items()
            ]
        tuned_at = time.monotonic()
        outcomes = run_cases(cases, folder, jobs=args.jobs)
    print(_format(sorted(outcomes, key=lambda o: (o.case.trajectory, names.index(o.case.name)))))
    print(
        f"\n{len(cases)} runs in {time.monotonic() - tuned_at:.0f} s ({args.jobs} at a time) after "
        f"{tuned_at - started:.0f} s of tuning (budget {args.budget}), on {os.cpu_count()} CPUs; "
        "errors after 14 s (circle) / 8 s (route); 'tuned' = agvfmu tune of the warehouse route "
        "--also paper-circle --convergence-weight 10 with the vehicle file, then gateway --vehicle"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
