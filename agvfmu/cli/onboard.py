"""``agvfmu onboard``: the law as an ArduPilot Lua script, generated, uploaded, started, stopped, logged."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import typer

from ..errors import AgvfmuError
from .common import console, fail, output_file

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
    help="The tracker as an ArduPilot Rover Lua script: generate it, put it on the vehicle, run it, "
    "read its log.",
)

_CONNECT_HELP = "Connection string: tcp:HOST:PORT, tcpin:, udpin:, udpout:, or a serial DEVICE[,BAUD]."


@app.command("script")
def script(
    trajectory: str = typer.Option(
        ...,
        "--trajectory",
        help="Scenario name/file, or inline: 'line v=0.5', 'arc v=0.5 omega=0.25', "
        "'route v=0.5 ramp=1: line 4; arc 1 90; line 2'.",
    ),
    vehicle: Path | None = typer.Option(
        None, "--vehicle", help="Vehicle file (agvfmu identify): map commands to its response, predict."
    ),
    gains: Path | None = typer.Option(
        None, "--gains", help="Scenario TOML whose [tracker] gains to use [default: the field gains]."
    ),
    out: Path = typer.Option(..., "--out", help="The Lua script to write (FILE.lua)."),
    predict: bool | None = typer.Option(
        None,
        "--predict/--no-predict",
        help="Predict the pose over the vehicle's dead times [default: on with --vehicle].",
    ),
    rate: float = typer.Option(50.0, "--rate", help="The script's rate, Hz (1-100)."),
    duration: float | None = typer.Option(
        None,
        "--duration",
        help="AGV_DUR's default: reference time to track, s [default: the scenario's stop time].",
    ),
) -> None:
    """Generate the onboard script (the law traced from agvfmu's core, the trajectory, the safety)."""
    from ..onboard.script import generate_script, make_onboard_plan

    try:
        if out.suffix != ".lua":
            raise AgvfmuError(f"--out {out}: an ArduPilot script must end in .lua")
        output_file(out, "--out")
        plan = make_onboard_plan(trajectory, vehicle, gains, predict, rate, duration)
        text = generate_script(plan)
        out.write_text(text, encoding="utf-8")
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    mapping = "none" if plan.response is None else ("mapping and prediction" if plan.predict else "mapping")
    console.print(f"wrote {out} ({len(text.encode())} bytes): {plan.title}; vehicle response: {mapping}")


@app.command("upload")
def upload(
    script_file: Path = typer.Argument(..., metavar="FILE.lua", help="The script to put on the vehicle."),
    connect: str = typer.Option(..., "--connect", help=_CONNECT_HELP),
    remote_dir: str | None = typer.Option(
        None,
        "--remote-dir",
        help="The vehicle's scripts folder [default: /APM/scripts, else /scripts (SITL)].",
    ),
    timeout: float = typer.Option(10.0, "--timeout", help="s to wait for each answer of the vehicle."),
) -> None:
    """Put the script on the vehicle (MAVLink FTP), restart its scripting, wait for the script's "ready"."""
    from ..onboard.session import open_session

    try:
        if not script_file.is_file():
            raise AgvfmuError(f"{script_file}: no such file")
        if script_file.suffix != ".lua":
            raise AgvfmuError(f"{script_file}: not a Lua script (.lua)")
        with open_session(connect, timeout) as session:
            remote = session.upload(script_file, remote_dir)
            said = next((t for t in reversed(session.texts) if t.startswith("AGV: ready")), "")
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    console.print(f"uploaded {script_file} to {remote}, scripting restarted: {said}")


@app.command("start")
def start(
    connect: str = typer.Option(..., "--connect", help=_CONNECT_HELP),
    arm: bool = typer.Option(
        False, "--arm", help="Set GUIDED and arm the vehicle (else it must be armed in GUIDED)."
    ),
    timeout: float = typer.Option(10.0, "--timeout", help="s to wait for each answer of the vehicle."),
) -> None:
    """Start a run of the onboard script (AGV_ENABLE 1) on a vehicle armed in GUIDED."""
    from ..onboard.session import open_session

    try:
        with open_session(connect, timeout) as session:
            started = session.start(arm=arm)
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    console.print(f"run {started.run} started: {started.text}")


@app.command("stop")
def stop(
    connect: str = typer.Option(..., "--connect", help=_CONNECT_HELP),
    timeout: float = typer.Option(10.0, "--timeout", help="s to wait for each answer of the vehicle."),
) -> None:
    """Stop the run (AGV_ENABLE 0): the script sends zero speed and turn rate and says why it stopped."""
    from ..onboard.session import open_session

    try:
        with open_session(connect, timeout) as session:
            said = session.stop()
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    console.print(f"stopped: {said}")


@app.command("log")
def log(
    out: Path = typer.Option(..., "--out", help="The CSV to write (the gateway's --log columns, and more)."),
    connect: str | None = typer.Option(
        None, "--connect", help=_CONNECT_HELP + " The logs are read over FTP."
    ),
    log_file: list[Path] = typer.Option(
        [], "--file", help="A dataflash log (.BIN) already copied from the vehicle (its SD card), instead."
    ),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Also draw the run's figure (OUT with .png)."),
    run: int | None = typer.Option(None, "--run", help="The run to read [default: the last one logged]."),
    after: float = typer.Option(8.0, "--after", help="The summary's errors after this many s of the run."),
    logs: int = typer.Option(3, "--logs", help="How many of the newest dataflash logs to look through."),
    remote_dir: str | None = typer.Option(
        None, "--remote-dir", help="The vehicle's log folder [default: /APM/LOGS, else /logs (SITL)]."
    ),
    timeout: float = typer.Option(10.0, "--timeout", help="s to wait for each answer of the vehicle."),
) -> None:
    """The last run's log (dataflash, over MAVLink FTP or from a file) as the gateway's CSV and figure."""
    from ..onboard.logread import plot_run, read_dataflash, run_errors, runs_from_records, write_csv
    from ..onboard.session import open_session

    try:
        if (connect is None) == (not log_file):
            raise AgvfmuError("give --connect URL (the logs over MAVLink FTP) or --file LOG.BIN, one of them")
        for path in log_file:
            if not path.is_file():
                raise AgvfmuError(f"--file {path}: no such file")
        output_file(out, "--out")
        with tempfile.TemporaryDirectory(prefix="agvfmu-onboard-") as folder:
            if connect is not None:
                with open_session(connect, timeout) as session:
                    paths = session.fetch_logs(Path(folder), logs, remote_dir)
            else:
                paths = list(reversed(log_file))  # the last one given is the newest
            found, source = None, ""
            for path in paths:  # newest first
                runs = [r for r in runs_from_records(read_dataflash(path)) if r.rows]
                if run is not None:
                    runs = [r for r in runs if r.run == run]
                if runs:
                    found, source = runs[-1], path.name
                    break
        if found is None:
            which = f"run {run}" if run is not None else "a run of the onboard script"
            raise AgvfmuError(f"no {which} in {len(paths)} dataflash log(s)")
        write_csv(found, out)
        figure = plot_run(found, out.with_suffix(".png")) if plot and found.tracking else None
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    errors = run_errors(found, after)
    summary = {
        "run": found.run, "log": source, "rows": len(found.rows), "stop": found.stop,
        f"error_after_{after:g}s_max_m": errors["max"], f"error_after_{after:g}s_rms_m": errors["rms"],
    }  # fmt: skip
    console.print(f"wrote {out}" + (f" and {figure}" if figure else ""))
    console.print("summary: " + json.dumps(summary), highlight=False, soft_wrap=True)
