"""``agvfmu gateway``: the MAVLink gateway command of the command line."""

from __future__ import annotations

import enum
import json
import logging
import math
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import typer
from rich.text import Text

from ..errors import AgvfmuError
from .common import Interrupted, check_connection, console, errors, fail, flag_names, fmu_file, output_file

if TYPE_CHECKING:
    from rich.logging import RichHandler

# The options' defaults are GatewayConfig()'s own, written out so that the command line starts
# without loading the MAVLink layer (pymavlink); tests/test_cli_startup.py checks they agree.
_GATEWAY = SimpleNamespace(
    rate=25.0, pose_rate=0.0, pose_stale=0.5, heartbeat_timeout=2.0, connect_timeout=10.0,
    arm_timeout=90.0, speed_max=0.0, yaw_rate_max=0.0, max_error=1.0, pinned_time=1.0,
    on_exit="hold", target_system=0, system_id=1, component_id=191,
)  # fmt: skip
_GATEWAY_FLAGS = {
    name: "--" + name.replace("_", "-")
    for name in ("rate", "pose_rate", "duration", "pose_stale", "heartbeat_timeout", "connect_timeout",
                 "arm_timeout", "speed_max", "yaw_rate_max", "max_error", "pinned_time", "target_system",
                 "system_id", "component_id")
}  # fmt: skip


class ExitChoice(str, enum.Enum):
    """The values of ``--on-exit``: :class:`agvfmu.mavlink.vehicle.OnExit`'s (a test checks)."""

    HOLD = "hold"
    STAY = "stay"
    DISARM = "disarm"


def _setup_logging(verbose: bool) -> RichHandler:
    from rich.logging import RichHandler

    root = logging.getLogger("agvfmu")
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    for handler in root.handlers:
        if isinstance(handler, RichHandler):
            return handler
    handler = RichHandler(console=errors, show_path=False, markup=False)
    root.addHandler(handler)
    return handler


@contextmanager
def _live_status(runner: Any, handler: RichHandler) -> Iterator[None]:
    """The status line, live on a terminal; the log lines printed above it, never across it.

    Rich's Live redraws its line in place; a log line written to the same terminal by another
    console would be drawn over (Rich consoles write to the real stderr, past Live's
    redirection). So while the line is live and the log goes to the same terminal, the log
    handler prints through the Live's own console, which puts each line above the status.
    The status line's last drawing is the state the run ended in.
    """
    if not console.is_terminal:
        yield
        return
    from rich.live import Live

    with Live(get_renderable=lambda: _status_line(runner.status), console=console) as live:
        shared = errors.is_terminal and handler.console is errors
        if shared:
            handler.console = live.console
        try:
            yield
        finally:
            if shared:
                handler.console = errors


def _status_line(status: Any) -> Text:
    def num(value: float, unit: str) -> str:
        return "-" if math.isnan(value) else f"{value:+.3f} {unit}"

    line = Text()
    line.append(f"{status.state:<34}", style="bold green" if status.state == "tracking" else "bold yellow")
    line.append(f" {status.mode}{' armed' if status.armed else ''}  ")
    line.append(f"x_e {num(status.x_e, 'm')}  y_e {num(status.y_e, 'm')}  θ_e {num(status.theta_e, 'rad')}  ")
    line.append(f"v {status.v:+.2f} m/s  ω {status.omega:+.2f} rad/s  pose {status.pose_rate:.0f} Hz")
    if status.state.startswith("stopped"):
        line.append("  (zero setpoints sent)")
    if status.statustext:
        line.append(f"  | {status.statustext}", style="dim")
    return line


def gateway(
    connect: str = typer.Option(
        ...,
        "--connect",
        help="Connection string: tcp:HOST:PORT, tcpin:, udpin:, udpout:, or a serial DEVICE[,BAUD].",
    ),
    baud: int | None = typer.Option(
        None, "--baud", help="Serial baud rate [default: the DEVICE,BAUD of --connect, else 115200]."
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
    allow_boat: bool = typer.Option(
        False, "--allow-boat", help="Also drive an ArduPilot Rover that says it is a boat (SURFACE_BOAT)."
    ),
    absolute: bool = typer.Option(False, "--absolute", help="Reference in local NED as given, not relative."),
    log_file: Path | None = typer.Option(None, "--log", help="CSV, one row per control tick."),
    fmu: Path | None = typer.Option(None, "--fmu", help="Compute the commands with this AGVTracker.fmu."),
    gains: Path | None = typer.Option(
        None,
        "--gains",
        help="Scenario TOML whose [tracker] gains to use [default: the field gains, not the scenario's].",
    ),
    vehicle: str | None = typer.Option(
        None,
        "--vehicle",
        help="Vehicle file (agvfmu identify) or a shipped vehicle's name: map commands to its response, "
        "predict.",
    ),
    predict: bool | None = typer.Option(
        None,
        "--predict/--no-predict",
        help="Feed the law the pose predicted over the vehicle's delays [default: on with --vehicle].",
    ),
    speed_bias: bool = typer.Option(
        True,
        "--speed-bias/--no-speed-bias",
        help="With --vehicle: ask the speed less the live bias of the vehicle's reported speed against "
        "its pose's.",
    ),
    signing_key: Path | None = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file."),
    allow_unsigned: bool = typer.Option(
        False, "--allow-unsigned", help="With a key, still accept unsigned input."
    ),
    speed_max: float = typer.Option(
        _GATEWAY.speed_max,
        "--speed-max",
        help="Speed limit, m/s [default: the vehicle's WP_SPEED; needed when that is 0].",
    ),
    yaw_rate_max: float = typer.Option(
        _GATEWAY.yaw_rate_max,
        "--yaw-rate-max",
        help="Yaw-rate limit, rad/s [default: the vehicle's ATC_STR_RAT_MAX; needed when that is 0].",
    ),
    max_error: float = typer.Option(
        _GATEWAY.max_error, "--max-error", help="End the run when the position error grows beyond, m."
    ),
    pinned_time: float = typer.Option(
        _GATEWAY.pinned_time, "--pinned-time", help="End the run when the commands stay at a limit for, s."
    ),
    on_exit: ExitChoice = typer.Option(
        _GATEWAY.on_exit,
        "--on-exit",
        help="Leave the vehicle: hold (HOLD, if the gateway set GUIDED or armed it), stay, or disarm.",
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
    target_system: int = typer.Option(
        _GATEWAY.target_system,
        "--target-system",
        help="The vehicle's MAVLink system id [default: 0 = the first autopilot heard].",
    ),
    system_id: int = typer.Option(_GATEWAY.system_id, "--system-id", help="The gateway's MAVLink system id."),
    component_id: int = typer.Option(
        _GATEWAY.component_id, "--component-id", help="The gateway's component id (onboard computer)."
    ),
    verbose: bool = typer.Option(False, "--verbose", help="Debug logging."),
) -> None:
    """Drive a MAVLink vehicle (ArduPilot Rover, GUIDED) along a trajectory with the backstepping law."""
    from ..core.params import FIELD_GAINS
    from ..mavlink.compensate import check_turns
    from ..mavlink.control import FMULaw, InProcessLaw
    from ..mavlink.gateway import Gateway, GatewayConfig, OnExit
    from ..mavlink.link import Link, load_signing_key
    from ..mavlink.plan import make_plan
    from ..sim.scenarios import vehicle_path
    from ..sim.vehiclefile import load_vehicle

    handler = _setup_logging(verbose)
    try:
        check_connection(connect, baud)
        try:
            plan = make_plan(trajectory, gains, FIELD_GAINS)
        except AgvfmuError as error:
            said = str(error)
            if "--gains" not in said:  # name the flag, and the file once
                said = said if said.startswith(trajectory) else f"{trajectory}: {said}"
                said = f"--trajectory {said}"
            raise AgvfmuError(said) from None
        response = load_vehicle(vehicle_path(vehicle)).response if vehicle is not None else None
        if predict and response is None:
            raise ValueError("--predict needs --vehicle FILE (the vehicle's measured response)")
        check_turns(plan.reference(), response)
        track_time = plan.scenario.stop_time if duration is None else duration
        try:
            config = GatewayConfig(
                rate=rate, pose_rate=pose_rate, duration=track_time,
                arm=arm, allow_boat=allow_boat, absolute=absolute, pose_stale=pose_stale,
                heartbeat_timeout=heartbeat_timeout, connect_timeout=connect_timeout, arm_timeout=arm_timeout,
                speed_max=speed_max, yaw_rate_max=yaw_rate_max, max_error=max_error, pinned_time=pinned_time,
                on_exit=OnExit(on_exit.value), response=response,
                predict=response is not None if predict is None else predict, speed_bias=speed_bias,
                target_system=target_system, system_id=system_id, component_id=component_id,
            )  # fmt: skip
        except ValueError as error:
            raise ValueError(flag_names(str(error), _GATEWAY_FLAGS)) from None
        key = load_signing_key(signing_key) if signing_key is not None else None
        if fmu is not None:
            fmu_file(fmu, "--fmu")
        if log_file is not None:
            output_file(log_file, "--log")
        law = FMULaw(fmu, plan.scenario) if fmu is not None else InProcessLaw(plan.scenario)
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    interrupted: list[int] = []

    def stop_on(number: int, _frame: Any) -> None:
        interrupted.append(number)
        runner.request_stop(signal.Signals(number).name)

    try:
        with Link(connect, system_id, component_id, key, not allow_unsigned, baud) as link:
            runner = Gateway(link, plan, law, config, log_file)
            previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
            for s in previous:
                signal.signal(s, stop_on)
            try:
                with _live_status(runner, handler):
                    result = runner.run()
            finally:
                for s, old in previous.items():
                    signal.signal(s, old)
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    finally:
        law.close()
    summary = {
        "reason": result.reason, "engaged": result.engaged, "ticks": result.ticks,
        "setpoints": result.setpoints, "zero_setpoints": result.zero_setpoints,
        "fault": result.fault, "left_in": result.left_in, "pose_rate": result.pose_rate,
        "control_rate": result.control_rate, "speed_max": result.speed_max,
        "yaw_rate_max": result.yaw_rate_max, "foreign": result.foreign, "early": result.early,
        "other_components": result.other_components, "old_poses": result.old_poses, **result.counters,
    }  # fmt: skip
    stopped = "zero setpoints sent, " if result.engaged else ""
    console.print(f"gateway finished: {result.reason} ({stopped}vehicle {result.left_in})", highlight=False)
    console.print("summary: " + json.dumps(summary), highlight=False, soft_wrap=True)
    if result.fault is not None:
        raise fail(f"stopped: {result.fault}")
    if interrupted:  # the vehicle was stopped first (zero setpoints, then HOLD as --on-exit says)
        raise Interrupted(interrupted[0])
