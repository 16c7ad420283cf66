"""``agvfmu gateway``: the MAVLink gateway command of the command line."""

from __future__ import annotations

import json
import logging
import math
import signal
from pathlib import Path
from typing import Any

import typer
from rich.live import Live
from rich.logging import RichHandler
from rich.text import Text

from ..errors import AgvfmuError
from ..mavlink.gateway import GatewayConfig
from .common import console, errors, fail, fmu_file, output_file

_GATEWAY = GatewayConfig()  # the options' defaults are the configurations' own


def _setup_logging(verbose: bool) -> None:
    root = logging.getLogger("agvfmu")
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    if not any(isinstance(h, RichHandler) for h in root.handlers):
        root.addHandler(RichHandler(console=errors, show_path=False, markup=False))


def _status_line(status: Any) -> Text:
    def num(value: float, unit: str) -> str:
        return "-" if math.isnan(value) else f"{value:+.3f} {unit}"

    line = Text()
    line.append(f"{status.state:<34}", style="bold green" if status.state == "tracking" else "bold yellow")
    line.append(f" {status.mode}{' armed' if status.armed else ''}  ")
    line.append(f"x_e {num(status.x_e, 'm')}  y_e {num(status.y_e, 'm')}  θ_e {num(status.theta_e, 'rad')}  ")
    line.append(f"v {status.v:+.2f} m/s  ω {status.omega:+.2f} rad/s  pose {status.pose_rate:.0f} Hz")
    if status.statustext:
        line.append(f"  | {status.statustext}", style="dim")
    return line


def gateway(
    connect: str = typer.Option(
        ..., "--connect", help="pymavlink connection string, e.g. tcp:127.0.0.1:5760."
    ),
    trajectory: str = typer.Option(
        ...,
        "--trajectory",
        help="Scenario name/file, or inline: 'line v=0.5', 'arc v=0.5 omega=0.25', "
        "'route v=0.5 ramp=1: line 4; arc 1 90; line 2'.",
    ),  # fmt: skip
    duration: float | None = typer.Option(
        None,
        "--duration",
        help="Reference time to track, s [default: the scenario's stop time; 0 = until stopped].",
    ),
    rate: float = typer.Option(_GATEWAY.rate, "--rate", help="Control rate, Hz."),
    pose_rate: float = typer.Option(
        _GATEWAY.pose_rate, "--pose-rate", help="Pose stream rate to ask for, Hz [default: --rate]."
    ),
    arm: bool = typer.Option(False, "--arm", help="Set GUIDED and arm the vehicle (else wait for a person)."),
    absolute: bool = typer.Option(False, "--absolute", help="Reference in local NED as given, not relative."),
    log_file: Path | None = typer.Option(None, "--log", help="CSV, one row per control tick."),
    fmu: Path | None = typer.Option(None, "--fmu", help="Compute the commands with this AGVTracker.fmu."),
    gains: Path | None = typer.Option(None, "--gains", help="Scenario TOML whose [tracker] gains to use."),
    signing_key: Path | None = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file."),
    allow_unsigned: bool = typer.Option(
        False, "--allow-unsigned", help="With a key, still accept unsigned input."
    ),
    speed_max: float = typer.Option(
        _GATEWAY.speed_max, "--speed-max", help="Speed limit, m/s [default: the vehicle's WP_SPEED]."
    ),
    yaw_rate_max: float = typer.Option(
        _GATEWAY.yaw_rate_max, "--yaw-rate-max", help="Yaw-rate limit, rad/s (0 = none)."
    ),
    pose_stale: float = typer.Option(
        _GATEWAY.pose_stale, "--pose-stale", help="Stop when the pose is older than this, s."
    ),
    heartbeat_timeout: float = typer.Option(
        _GATEWAY.heartbeat_timeout, "--heartbeat-timeout", help="Stop when heartbeat lost for, s."
    ),
    connect_timeout: float = typer.Option(
        _GATEWAY.connect_timeout, "--connect-timeout", help="Wait for the vehicle's HEARTBEAT, s."
    ),
    arm_timeout: float = typer.Option(
        _GATEWAY.arm_timeout, "--arm-timeout", help="With --arm: give up after, s."
    ),
    system_id: int = typer.Option(_GATEWAY.system_id, "--system-id", help="The gateway's MAVLink system id."),
    component_id: int = typer.Option(
        _GATEWAY.component_id, "--component-id", help="The gateway's component id (onboard computer)."
    ),
    verbose: bool = typer.Option(False, "--verbose", help="Debug logging."),
) -> None:
    """Drive a MAVLink vehicle (ArduPilot Rover, GUIDED) along a trajectory with the backstepping law."""
    from ..mavlink.control import FMULaw, InProcessLaw
    from ..mavlink.gateway import Gateway, GatewayConfig
    from ..mavlink.link import Link, load_signing_key
    from ..mavlink.plan import make_plan

    _setup_logging(verbose)
    try:
        plan = make_plan(trajectory, gains)
        track_time = plan.scenario.stop_time if duration is None else duration
        config = GatewayConfig(
            rate=rate, pose_rate=pose_rate, duration=track_time,
            arm=arm, absolute=absolute, pose_stale=pose_stale, heartbeat_timeout=heartbeat_timeout,
            connect_timeout=connect_timeout, arm_timeout=arm_timeout, speed_max=speed_max,
            yaw_rate_max=yaw_rate_max, system_id=system_id, component_id=component_id,
        )  # fmt: skip
        key = load_signing_key(signing_key) if signing_key is not None else None
        if fmu is not None:
            fmu_file(fmu, "--fmu")
        if log_file is not None:
            output_file(log_file, "--log")
        law = FMULaw(fmu, plan.scenario) if fmu is not None else InProcessLaw(plan.scenario)
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    try:
        with Link(connect, system_id, component_id, key, not allow_unsigned) as link:
            runner = Gateway(link, plan, law, config, log_file)
            previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
            for s in previous:
                signal.signal(s, lambda number, _frame: runner.request_stop(signal.Signals(number).name))
            try:
                if console.is_terminal:
                    with Live(get_renderable=lambda: _status_line(runner.status), console=console):
                        result = runner.run()
                else:
                    result = runner.run()
            finally:
                for s, handler in previous.items():
                    signal.signal(s, handler)
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    finally:
        law.close()
    summary = {
        "reason": result.reason, "engaged": result.engaged, "ticks": result.ticks,
        "setpoints": result.setpoints, "zero_setpoints": result.zero_setpoints,
        "pose_rate": result.pose_rate, "speed_max": result.speed_max, "foreign": result.foreign,
        **result.counters,
    }  # fmt: skip
    console.print(f"gateway finished: {result.reason}", highlight=False)
    console.print("summary: " + json.dumps(summary), highlight=False, soft_wrap=True)
