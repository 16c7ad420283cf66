"""``agvfmu simrover``: the simulated ArduPilot Rover on a MAVLink link, from the command line."""

from __future__ import annotations

import dataclasses
import math
import signal
from pathlib import Path
from types import SimpleNamespace

import typer

from ..errors import AgvfmuError
from .common import Interrupted, check_connection, console, fail, flag_names
from .mavlink import _setup_logging

# The options' defaults are SimRoverOptions()'s own, written out so that the command line starts
# without loading the MAVLink layer; tests/test_cli_startup.py checks they agree.
_ROVER = SimpleNamespace(ready_delay=5.0, max_message_rate=40.0, wp_speed=2.0, turn_rate_max=120.0,
                         north=0.0, east=0.0, yaw=0.0)  # fmt: skip
FRAME_NAMES = ("skid", "ackermann")
"""The values of ``--frame``: :data:`agvfmu.mavlink.simrover.FRAMES`' names."""
_FLAGS = {
    "SimRoverOptions.ready_delay": "--ready-delay", "SimRoverOptions.max_message_rate": "--max-rate",
    "SimRoverOptions.wp_speed": "--wp-speed", "SimRoverOptions.turn_rate_max": "--turn-rate-max",
    "SimRoverOptions.noise_position_std": "--noise-position",
    "SimRoverOptions.noise_heading_std": "--noise-heading",
    "SimRoverOptions.noise_speed_std": "--noise-speed",
    "SimRoverOptions.noise_yaw_rate_std": "--noise-yaw-rate", "SimRoverOptions.noise_seed": "--seed",
    "SimRoverOptions.velocity_bias": "--velocity-bias",
    "SimRoverOptions.north": "--north", "SimRoverOptions.east": "--east", "SimRoverOptions.yaw": "--yaw-deg",
    "Response.speed_dead_time": "--speed-dead-time", "Response.yaw_dead_time": "--yaw-dead-time",
    "Response.speed_lag": "--speed-lag", "Response.yaw_lag": "--yaw-lag", "Response.accel_max": "--accel",
    "Response.speed_gain": "--speed-gain", "Response.yaw_gain": "--yaw-gain",
    "Response.pose_delay": "--pose-delay",
}  # fmt: skip


def simrover(
    connect: str = typer.Option(
        "tcpin:127.0.0.1:5760", "--connect", help="Where to listen or send (pymavlink connection string)."
    ),
    duration: float = typer.Option(0.0, "--duration", help="Run for this long, s (0 = until interrupted)."),
    ready_delay: float = typer.Option(
        _ROVER.ready_delay, "--ready-delay", help="Arming refused for this long after start, s."
    ),
    max_rate: float = typer.Option(
        _ROVER.max_message_rate, "--max-rate", help="Stream rates above this are DENIED, Hz."
    ),
    wp_speed: float = typer.Option(_ROVER.wp_speed, "--wp-speed", help="WP_SPEED: the speed cap, m/s."),
    frame: str = typer.Option(
        "skid", "--frame", help="Vehicle response: skid (skid steer, DESIGN §8) or ackermann (car-like)."
    ),
    vehicle_file: str | None = typer.Option(
        None,
        "--vehicle",
        help="Vehicle file (agvfmu identify) or a shipped vehicle's name, whose response to simulate "
        "instead.",
    ),
    speed_dead_time: float | None = typer.Option(None, "--speed-dead-time", help="Speed dead time, s."),
    yaw_dead_time: float | None = typer.Option(None, "--yaw-dead-time", help="Yaw-rate dead time, s."),
    speed_lag: float | None = typer.Option(None, "--speed-lag", help="Speed lag time constant, s."),
    yaw_lag: float | None = typer.Option(None, "--yaw-lag", help="Yaw-rate lag time constant, s."),
    accel: float | None = typer.Option(
        None, "--accel", help="Limit on the speed setpoint's rate (ATC_ACCEL_MAX), m/s^2 (0 = none)."
    ),
    speed_gain: float | None = typer.Option(None, "--speed-gain", help="Speed delivered per speed asked."),
    yaw_gain: float | None = typer.Option(None, "--yaw-gain", help="Yaw rate delivered per yaw rate asked."),
    pose_delay: float | None = typer.Option(None, "--pose-delay", help="Poses go out this late, s."),
    turn_rate_max: float = typer.Option(
        _ROVER.turn_rate_max, "--turn-rate-max", help="ATC_STR_RAT_MAX: turn-rate cap, deg/s (0 = none)."
    ),
    noise_position: float = typer.Option(0.0, "--noise-position", help="Position noise (std), m."),
    noise_heading: float = typer.Option(0.0, "--noise-heading", help="Yaw noise (std), rad."),
    noise_speed: float = typer.Option(0.0, "--noise-speed", help="Velocity noise (std), m/s."),
    noise_yaw_rate: float = typer.Option(0.0, "--noise-yaw-rate", help="Yaw-speed noise (std), rad/s."),
    velocity_bias: float = typer.Option(
        0.0,
        "--velocity-bias",
        help="Reported speed this much below the pose's, m/s; the speed loop closes on it (SITL's EKF).",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise."),
    north: float = typer.Option(_ROVER.north, "--north", help="Start position north, m."),
    east: float = typer.Option(_ROVER.east, "--east", help="Start position east, m."),
    yaw_deg: float = typer.Option(
        math.degrees(_ROVER.yaw), "--yaw-deg", help="Start yaw, degrees clockwise from north."
    ),
    signing_key: Path | None = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file."),
    allow_unsigned: bool = typer.Option(
        False, "--allow-unsigned", help="With a key, still accept unsigned input."
    ),
    verbose: bool = typer.Option(False, "--verbose", help="Debug logging."),
) -> None:
    """A simulated ArduPilot Rover in GUIDED mode on a MAVLink link, in real time (see the README)."""
    from ..mavlink.link import load_signing_key
    from ..mavlink.simrover import FRAMES, SimRover, SimRoverOptions
    from ..sim.scenarios import vehicle_path
    from ..sim.vehiclefile import load_vehicle

    _setup_logging(verbose)
    try:
        check_connection(connect, None)
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"--duration must be >= 0 s (0 = until interrupted), got {duration!r}")
        if frame not in FRAMES:
            raise ValueError(f"--frame must be one of {', '.join(FRAMES)}, got {frame!r}")
        if vehicle_file is not None:
            response = load_vehicle(vehicle_path(vehicle_file)).response
        else:
            response = FRAMES[frame]
        overrides = {
            "speed_dead_time": speed_dead_time, "yaw_dead_time": yaw_dead_time, "speed_lag": speed_lag,
            "yaw_lag": yaw_lag, "accel_max": accel, "speed_gain": speed_gain, "yaw_gain": yaw_gain,
            "pose_delay": pose_delay,
        }  # fmt: skip
        try:
            response = dataclasses.replace(response, **{k: v for k, v in overrides.items() if v is not None})
            options = SimRoverOptions(
                ready_delay=ready_delay, max_message_rate=max_rate, wp_speed=wp_speed, response=response,
                turn_rate_max=turn_rate_max, noise_position_std=noise_position,
                noise_heading_std=noise_heading, noise_speed_std=noise_speed,
                noise_yaw_rate_std=noise_yaw_rate, noise_seed=seed, velocity_bias=velocity_bias,
                north=north, east=east, yaw=math.radians(yaw_deg),
            )  # fmt: skip
        except ValueError as error:
            raise ValueError(flag_names(str(error), _FLAGS)) from None
        key = load_signing_key(signing_key) if signing_key is not None else None
        rover = SimRover(connect, options, key, not allow_unsigned)
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    host, port = rover.link.local_address() if not connect.startswith("udpout") else ("", 0)
    console.print(f"simrover on {connect}" + (f" (bound to {host}:{port})" if port else ""), highlight=False)
    interrupted: list[int] = []

    def stop_on(number: int, _frame: object) -> None:
        interrupted.append(number)
        rover.stop()

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, stop_on)
    try:
        rover.run(duration or None)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    console.print(f"simrover stopped; {len(rover.setpoints)} setpoints received", highlight=False)
    if interrupted:
        raise Interrupted(interrupted[0])
