"""``agvfmu identify``'s accuracy against the truth, on simulated rovers of known response.

Each :class:`IdentifySetting` is a simulated rover (``agvfmu simrover --vehicle TRUTH.toml``
with its noise options) and ``agvfmu identify --arm`` against it, each pair in its own
processes, all settings at once (:func:`run_settings`; real time, so about 25 s for all).
:func:`accuracy_rows` compares each vehicle file written with the truth, and
:func:`accuracy_table` prints it. ``python -m agvfmu.tools.bench.identify`` (or
``agvfmu bench --identify``) runs and prints it. Nothing here passes or fails.
"""

from __future__ import annotations

import os
import selectors
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ...core import Response
from ...mavlink.simrover import ACKERMANN, SKID_STEER
from ...sim.vehiclefile import VehicleFile, load_vehicle, write_vehicle

__all__ = [
    "IdentifySetting",
    "IdentifyOutcome",
    "SETTINGS",
    "COMPARED",
    "NOISE",
    "run_settings",
    "accuracy_rows",
    "accuracy_table",
    "main",
]

_LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class IdentifySetting:
    """A simulated rover of known response: its name, its Response, its measurement noise (std)."""

    name: str
    response: Response
    noise_position_std: float = 0.0
    noise_heading_std: float = 0.0
    noise_speed_std: float = 0.0
    noise_yaw_rate_std: float = 0.0

    @property
    def noisy(self) -> bool:
        return any(
            getattr(self, f"noise_{n}_std") > 0.0 for n in ("position", "heading", "speed", "yaw_rate")
        )


SETTINGS = (
    IdentifySetting("skid steer (simrover defaults)", SKID_STEER),
    IdentifySetting(
        "speed dead time 0.1 s, yaw lag 0.1 s", replace(SKID_STEER, speed_dead_time=0.1, yaw_lag=0.1)
    ),
    IdentifySetting(
        "speed dead time 0.35 s, 0.5 m/s^2, gains 0.9 / 0.8",
        replace(SKID_STEER, speed_dead_time=0.35, accel_max=0.5, speed_gain=0.9, yaw_gain=0.8),
    ),
    IdentifySetting("skid steer with noise", SKID_STEER, 0.01, 0.005, 0.02, 0.02),
    IdentifySetting("Ackermann (car-like)", ACKERMANN),
    IdentifySetting(
        "pose delay 0.05 s, yaw dead time 0.2 s", replace(SKID_STEER, pose_delay=0.05, yaw_dead_time=0.2)
    ),
)
"""The settings the tests and the bench identify."""

COMPARED = (
    "speed_dead_time", "speed_lag", "accel_max", "speed_gain", "speed_trim_time", "yaw_dead_time", "yaw_lag",
    "yaw_accel_max", "yaw_gain", "yaw_full_speed", "turn_radius_min", "pose_delay",
)  # fmt: skip
"""The response's fields compared with the truth."""

NOISE = ("noise_position_std", "noise_heading_std", "noise_speed_std", "noise_yaw_rate_std")
"""The noise figures compared with the truth (the plant section's and the fit's)."""


@dataclass(frozen=True)
class IdentifyOutcome:
    """One setting's run: the identify command's status and output, the file it wrote, its wall time (s)."""

    setting: IdentifySetting
    returncode: int
    stdout: str
    stderr: str
    vehicle: VehicleFile | None
    wall_s: float


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((_LOOPBACK, 0))
        return int(probe.getsockname()[1])


def _agvfmu(*args: str) -> list[str]:
    return [sys.executable, "-m", "agvfmu", *args]


def _wait_for_line(process: subprocess.Popen[str], start: str, timeout: float) -> str:
    """The first line of ``process``'s stdout beginning with ``start`` (RuntimeError after ``timeout`` s)."""
    assert process.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if selector.select(deadline - time.monotonic()):
                line = process.stdout.readline()
                if not line:
                    break
                if line.startswith(start):
                    return line
    finally:
        selector.close()
    raise RuntimeError(f"no {start!r} line from {' '.join(map(str, process.args))}")  # type: ignore[arg-type]


def run_settings(
    settings: Sequence[IdentifySetting] = SETTINGS,
    folder: Path | None = None,
    identify_args: Sequence[str] = (),
    timeout: float = 180.0,
) -> list[IdentifyOutcome]:
    """Identify every setting at once: a simrover and ``agvfmu identify --arm`` each, in processes.

    Parameters
    ----------
    settings : sequence of IdentifySetting
    folder : Path, optional
        Where the truth and the identified vehicle files go (a temporary folder otherwise).
    identify_args : sequence of str
        More options for every ``agvfmu identify``.
    timeout : float
        s: any process still running after this is killed (its outcome has status -9).
    """
    with tempfile.TemporaryDirectory(prefix="agvfmu_identify_") as tmp:
        where = Path(folder) if folder is not None else Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        rovers: list[subprocess.Popen[str]] = []
        runs: list[tuple[subprocess.Popen[str], Path, float]] = []
        try:
            for i, setting in enumerate(settings):
                truth = write_vehicle(where / f"truth-{i}.toml", VehicleFile.from_response(setting.response))
                port = _free_tcp_port()
                rover = subprocess.Popen(
                    _agvfmu(
                        "simrover", "--connect", f"tcpin:{_LOOPBACK}:{port}", "--ready-delay", "0",
                        "--duration", f"{timeout:g}", "--vehicle", str(truth),
                        "--noise-position", f"{setting.noise_position_std:g}",
                        "--noise-heading", f"{setting.noise_heading_std:g}",
                        "--noise-speed", f"{setting.noise_speed_std:g}",
                        "--noise-yaw-rate", f"{setting.noise_yaw_rate_std:g}", "--seed", str(i + 1),
                    ),
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                )  # fmt: skip
                rovers.append(rover)
                _wait_for_line(rover, "simrover on", 30.0)
                out = where / f"identified-{i}.toml"
                command = _agvfmu(
                    "identify",
                    "--connect",
                    f"tcp:{_LOOPBACK}:{port}",
                    "--arm",
                    "--out",
                    str(out),
                    *identify_args,
                )
                process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                runs.append((process, out, time.monotonic()))
            outcomes = []
            deadline = time.monotonic() + timeout
            for (process, out, started), setting in zip(runs, settings, strict=True):
                try:
                    stdout, stderr = process.communicate(timeout=max(1.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    process.kill()
                    stdout, stderr = process.communicate()
                wall = time.monotonic() - started
                vehicle = load_vehicle(out) if process.returncode == 0 and out.is_file() else None
                outcomes.append(IdentifyOutcome(setting, process.returncode, stdout, stderr, vehicle, wall))
            return outcomes
        finally:
            for process in [run[0] for run in runs] + rovers:
                if process.poll() is None:
                    process.terminate()
                    try:
                        process.wait(timeout=10.0)
                    except subprocess.TimeoutExpired:
                        process.kill()
                        process.wait()
                if process.stdout is not None:
                    process.stdout.close()


def accuracy_rows(outcomes: Sequence[IdentifyOutcome]) -> list[dict[str, Any]]:
    """Per setting: each compared field's truth and identified value, the drive and wall time."""
    rows = []
    for outcome in outcomes:
        row: dict[str, Any] = {"setting": outcome.setting.name, "status": outcome.returncode}
        found = outcome.vehicle
        for name in COMPARED:
            truth = getattr(outcome.setting.response, name)
            row[name] = (truth, None if found is None else getattr(found.response, name))
        row["excitation_s"] = None if found is None else found.fit.get("excitation_s")
        row["wall_s"] = outcome.wall_s
        for name in NOISE:  # the position and heading noise are the plant's, the others the fit's
            section = {} if found is None else found.plant if name in found.plant else found.fit
            row[name] = (getattr(outcome.setting, name), section.get(name))
        rows.append(row)
    return rows


def _shown(name: str, pair: tuple[float, float | None]) -> str:
    truth, found = pair
    if found is None:
        return "-"
    if name.endswith(("dead_time", "delay")):
        return f"{found * 1e3:.1f} ms ({(found - truth) * 1e3:+.1f})"
    if name in NOISE and truth == 0.0:
        return f"{found:.2g} (truth 0)"
    if truth == 0.0:
        return f"{found:.3g} (truth 0)"
    return f"{found:.3g} ({100.0 * (found - truth) / truth:+.1f} %)"


def accuracy_table(rows: Sequence[dict[str, Any]]) -> Any:
    """A rich Table of :func:`accuracy_rows`: one column per setting, identified value (error) per field."""
    from rich.table import Table

    table = Table(title="agvfmu identify against simrover truths: identified value (error against the truth)")
    table.add_column("field")
    for row in rows:
        table.add_column(row["setting"])
    for name in COMPARED + NOISE:
        table.add_row(name, *(_shown(name, row[name]) for row in rows))
    table.add_row(
        "drive, s", *("-" if r["excitation_s"] is None else f"{r['excitation_s']:.1f}" for r in rows)
    )
    table.add_row("wall (drive + fit), s", *(f"{r['wall_s']:.1f}" for r in rows))
    return table


def main() -> None:
    """Run every setting and print the accuracy table (``python -m agvfmu.tools.bench.identify``)."""
    from rich.console import Console

    console = Console(width=None if sys.stdout.isatty() else 240, markup=False, highlight=False)
    started = time.monotonic()
    outcomes = run_settings()
    console.print(accuracy_table(accuracy_rows(outcomes)))
    for outcome in outcomes:
        if outcome.returncode != 0:
            console.print(f"{outcome.setting.name}: status {outcome.returncode}: {outcome.stderr.strip()}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    console.print(
        f"{len(outcomes)} settings in {time.monotonic() - started:.0f} s wall; load average {load:.2f}"
    )


if __name__ == "__main__":
    main()
