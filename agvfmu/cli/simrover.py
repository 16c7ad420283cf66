"""``agvfmu simrover``: the simulated ArduPilot Rover on a MAVLink link, from the command line."""

from __future__ import annotations

import dataclasses
import math
import signal
from pathlib import Path

import typer

from ..errors import AgvfmuError
from ..mavlink.simrover import SimRoverOptions
from .common import console, fail
from .mavlink import _setup_logging

_ROVER = SimRoverOptions()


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
    vehicle_file: Path | None = typer.Option(
        None, "--vehicle", help="Vehicle file (agvfmu identify) whose response to simulate instead."
    ),
    speed_dead_time: float | None = typer.Option(None, "--speed-dead-time", help="Speed dead time, s."),
    yaw_dead_time: float | None = typer.Option(None, "--yaw-dead-time", help="Yaw-rate dead time, s."),
    speed_lag: float | None = typer.Option(None, "--speed-lag", help="Speed lag time constant, s."),
    yaw_lag: float | None = typer.Option(None, "--yaw-lag", help="Yaw-rate lag time constant, s."),
    accel: float | None = typer.Option(None, "--accel", help="Acceleration limit, m/s^2 (0 = none)."),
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
    from ..sim.vehiclefile import load_vehicle

    _setup_logging(verbose)
    try:
        if frame not in FRAMES:
            raise ValueError(f"--frame must be one of {', '.join(FRAMES)}, got {frame!r}")
        response = load_vehicle(vehicle_file).response if vehicle_file is not None else FRAMES[frame]
        overrides = {
            "speed_dead_time": speed_dead_time, "yaw_dead_time": yaw_dead_time, "speed_lag": speed_lag,
            "yaw_lag": yaw_lag, "accel_max": accel, "speed_gain": speed_gain, "yaw_gain": yaw_gain,
            "pose_delay": pose_delay,
        }  # fmt: skip
        response = dataclasses.replace(response, **{k: v for k, v in overrides.items() if v is not None})
        options = SimRoverOptions(
            ready_delay=ready_delay, max_message_rate=max_rate, wp_speed=wp_speed, response=response,
            turn_rate_max=turn_rate_max, noise_position_std=noise_position, noise_heading_std=noise_heading,
            noise_speed_std=noise_speed, noise_yaw_rate_std=noise_yaw_rate, noise_seed=seed,
            north=north, east=east, yaw=math.radians(yaw_deg),
        )  # fmt: skip
        key = load_signing_key(signing_key) if signing_key is not None else None
        rover = SimRover(connect, options, key, not allow_unsigned)
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    host, port = rover.link.local_address() if not connect.startswith("udpout") else ("", 0)
    console.print(f"simrover on {connect}" + (f" (bound to {host}:{port})" if port else ""), highlight=False)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, lambda _n, _f: rover.stop())
    try:
        rover.run(duration or None)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    console.print(f"simrover stopped; {len(rover.setpoints)} setpoints received", highlight=False)
