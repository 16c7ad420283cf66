"""``agvfmu simrover``: the simulated ArduPilot Rover on a MAVLink link, from the command line."""

from __future__ import annotations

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
    dead_time: float = typer.Option(_ROVER.dead_time, "--dead-time", help="Vehicle dead time, s."),
    lag: float = typer.Option(_ROVER.wheel_lag, "--lag", help="Wheel-speed lag time constant, s."),
    accel: float = typer.Option(_ROVER.accel_max, "--accel", help="Acceleration limit, m/s^2 (0 = none)."),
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
    from ..mavlink.simrover import SimRover, SimRoverOptions

    _setup_logging(verbose)
    try:
        options = SimRoverOptions(
            ready_delay=ready_delay, max_message_rate=max_rate, wp_speed=wp_speed, dead_time=dead_time,
            wheel_lag=lag, accel_max=accel, north=north, east=east, yaw=math.radians(yaw_deg),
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
