"""``agvfmu identify``: measure a vehicle's response over MAVLink and write its vehicle file."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from types import SimpleNamespace

import typer

from ..errors import AgvfmuError
from .common import Interrupted, check_connection, console, fail, flag_names, output_file, stage
from .mavlink import _setup_logging

# The options' defaults are IdentifyConfig()'s own, written out so that the command line starts
# without loading the MAVLink layer and scipy; tests/test_cli_startup.py checks they agree.
_IDENTIFY = SimpleNamespace(
    speed=0.5, yaw_rate=1.0, space=4.0, connect_timeout=10.0, arm_timeout=90.0, target_system=0, system_id=1,
    component_id=191,
)  # fmt: skip
_IDENTIFY_FLAGS = {
    name: "--" + name.replace("_", "-")
    for name in ("speed", "yaw_rate", "space", "connect_timeout", "arm_timeout", "target_system", "system_id",
                 "component_id")
}  # fmt: skip


def identify(
    connect: str = typer.Option(
        ...,
        "--connect",
        help="Connection string: tcp:HOST:PORT, tcpin:, udpin:, udpout:, or a serial DEVICE[,BAUD].",
    ),
    out: Path = typer.Option(..., "--out", help="The vehicle file to write (TOML)."),
    arm: bool = typer.Option(False, "--arm", help="Set GUIDED and arm the vehicle (else wait for a person)."),
    allow_boat: bool = typer.Option(
        False, "--allow-boat", help="Also drive an ArduPilot Rover that says it is a boat (SURFACE_BOAT)."
    ),
    speed: float = typer.Option(_IDENTIFY.speed, "--speed", help="Largest speed asked, m/s."),
    yaw_rate: float = typer.Option(_IDENTIFY.yaw_rate, "--yaw-rate", help="Largest yaw rate asked, rad/s."),
    space: float = typer.Option(
        _IDENTIFY.space, "--space", help="Side of the square around the start to stay in, m."
    ),
    baud: int | None = typer.Option(
        None, "--baud", help="Serial baud rate [default: the DEVICE,BAUD of --connect, else 115200]."
    ),
    name: str = typer.Option("", "--name", help="The vehicle's name, kept in the file."),
    connect_timeout: float = typer.Option(
        _IDENTIFY.connect_timeout, "--connect-timeout", help="Wait for the vehicle's HEARTBEAT, s."
    ),
    arm_timeout: float = typer.Option(
        _IDENTIFY.arm_timeout, "--arm-timeout", help="Wait for GUIDED and armed, s."
    ),
    target_system: int = typer.Option(
        _IDENTIFY.target_system,
        "--target-system",
        help="The vehicle's MAVLink system id [default: 0 = the first autopilot heard].",
    ),
    system_id: int = typer.Option(_IDENTIFY.system_id, "--system-id", help="Our MAVLink system id."),
    component_id: int = typer.Option(
        _IDENTIFY.component_id, "--component-id", help="Our component id (onboard computer)."
    ),
    verbose: bool = typer.Option(False, "--verbose", help="Debug logging."),
) -> None:
    """Drive a short, bounded excitation in GUIDED, fit the vehicle's response, write a vehicle file.

    Steps and reversals of speed and yaw rate (in place where the vehicle can turn in place,
    while driving at two speeds), within --speed, --yaw-rate and a --space square around the
    start; the vehicle is stopped (and put back in HOLD if this command switched it) on any exit.
    """
    from rich.table import Table

    from ..mavlink.identify import Identifier, IdentifyConfig, check_space
    from ..mavlink.link import Link
    from ..sim.identification import identify_response
    from ..sim.vehiclefile import write_vehicle

    _setup_logging(verbose)
    try:
        check_connection(connect, baud)
        output_file(out, "--out")
        try:
            config = IdentifyConfig(
                speed=speed, yaw_rate=yaw_rate, space=space, arm=arm, allow_boat=allow_boat,
                connect_timeout=connect_timeout, arm_timeout=arm_timeout, target_system=target_system,
                system_id=system_id, component_id=component_id,
            )  # fmt: skip
        except ValueError as error:
            raise ValueError(flag_names(str(error), _IDENTIFY_FLAGS)) from None
        check_space(config, config.speed)
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    interrupted: list[int] = []

    def stop_on(number: int, _frame: object) -> None:
        interrupted.append(number)
        runner.request_stop(signal.Signals(number).name)

    try:
        with Link(connect, system_id, component_id, baud=baud) as link:
            runner = Identifier(link, config)
            previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
            for s in previous:
                signal.signal(s, stop_on)
            try:
                recording = runner.run()
            finally:
                for s, handler in previous.items():
                    signal.signal(s, handler)
        if interrupted:  # the vehicle is stopped; a partial record is not fitted
            raise Interrupted(interrupted[0])
        stage("fitting the vehicle's response to what was recorded (the core's rover model, least squares)")
        started = time.monotonic()
        found = identify_response(recording)
        fitted_in = time.monotonic() - started
        source = (
            f"agvfmu identify --connect {connect} --speed {runner.speed:g} --yaw-rate {runner.yaw_rate:g}"
        )
        write_vehicle(out, found.vehicle_file(name=name, source=source))
    except (AgvfmuError, ValueError, OSError) as error:
        if interrupted:
            raise Interrupted(interrupted[0]) from None
        raise fail(str(error)) from None
    table = Table(title=f"identified ({'car-like' if found.car_like else 'turns in place'})")
    for column in ("parameter", "value", "standard error"):
        table.add_column(column)
    for row in found.table():
        table.add_row(*row)
    console.print(table)
    for note in found.notes:
        console.print(f"note: {note}", highlight=False)
    console.print(
        f"drove {found.duration:.1f} s ({found.setpoints} setpoints, {found.samples} poses, at most "
        f"{found.excursion:.2f} m from the start); residual rms {found.speed_rms:.3g} m/s, "
        f"{found.yaw_rate_rms:.3g} rad/s; fitted in {fitted_in:.1f} s",
        highlight=False,
    )
    console.print(f"wrote {out}", highlight=False)
