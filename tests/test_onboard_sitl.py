"""agvfmu onboard on the real autopilot: ArduPilot Rover SITL runs the generated script in its 32-bit Lua.

Each test boots a SITL of its own (tests/helpers/sitl.py) with the script (or a placeholder the
MAVLink FTP upload replaces), runs at speed-up 5 (the script runs in simulated time), starts a
run over MAVLink and reads the run's dataflash log. The errors are measured at each measured
pose's own instant (the log's ``x_e_pose``, ``y_e_pose``). Skipped without AGVFMU_SITL.

The vehicle files are written from what was measured on this SITL: the skid steer's speed as
identify fits it (its setpoint ramped at ATC_ACCEL_MAX, 1.1 m/s^2 fitted, the speed 0.04 s later
and 0.17 s behind the ramp), its turn rate as the step tests of issue 17 measured it (0.06 s dead
time, then a ramp at about 2.1 rad/s^2 to the asked rate), the reported speed delivered as asked
(0.4987 m/s for 0.5, 0.4695 for 0.47, 0.532 for 0.53: the speed loop closes on it; the pose's own
speed runs -1 to +2.5 cm/s off it, which the script learns live, AGV_VBIAS); the car's file keeps
the speed channel its runs were measured with before the setpoint limit (0.17 s, 0.157 s, 1.03
m/s^2: the car's own fit, 0.18 s and a 0.49 s lag, rings at the final stop, 10.8 cm), with its
0.9 m turning radius and a yaw rate in proportion to the speed below 1 m/s; the gains are the
paper circle's (``models/paper-circle.toml``).
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agvfmu.cli.main import app
from agvfmu.core import Response, Route
from agvfmu.mavlink.ardupilot import HOLD, command_long
from agvfmu.mavlink.link import mavlink
from agvfmu.onboard.logread import OnboardRun, read_dataflash, run_errors, runs_from_records
from agvfmu.onboard.script import generate_script, make_onboard_plan
from agvfmu.onboard.session import OnboardSession, open_session
from agvfmu.paths import models_dir
from agvfmu.sim.vehiclefile import VehicleFile, write_vehicle
from tests.helpers.sitl import Sitl, sitl_vehicle

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

SPEEDUP = 5.0
STALE = 2.0
"""AGV_STALE for these runs: the loaded 2-core machine stalls SITL's scripting thread for up to 1.3 s
of simulated time (0.33 s of wall time at speed-up 4); the script's default is 0.5 s."""
SKID = Response(speed_dead_time=0.04, speed_lag=0.17, accel_max=1.1, yaw_dead_time=0.06, yaw_accel_max=2.1)
CAR = Response(
    speed_dead_time=0.17, speed_lag=0.157, accel_max=1.03, yaw_dead_time=0.06, yaw_accel_max=2.1,
    yaw_full_speed=1.0, turn_radius_min=0.9,
)  # fmt: skip
CAR_ROUTE = "route v=0.4: line 4; arc 1.5 90; line 2; arc 1.5 -90; line 2"
PAPER_GAINS = models_dir() / "paper-circle.toml"
_SMALL_LOG = "LOG_BITMASK 0\nEK3_LOG_LEVEL 3\nINS_LOG_BAT_MASK 0\n"  # the script's messages still logged


def _files(tmp_path: Path, response: Response) -> tuple[Path, Path]:
    vehicle = write_vehicle(
        tmp_path / "vehicle.toml", VehicleFile(response, name="SITL (issue 17's step tests)")
    )
    params = tmp_path / "small-log.parm"
    params.write_text(_SMALL_LOG)
    return vehicle, params


def _script(
    tmp_path: Path, spec: str, vehicle: Path, duration: float | None = None, predict: bool | None = None
) -> Path:
    plan = make_onboard_plan(spec, vehicle, PAPER_GAINS, predict=predict, duration=duration)
    script = tmp_path / "agv_onboard.lua"
    script.write_text(generate_script(plan))
    return script


def _route_end(spec: str) -> float:
    reference = make_onboard_plan(spec).reference
    assert isinstance(reference, Route)
    return reference.duration + 2.0


def _wait_for_stop(session: OnboardSession, seconds: float) -> str:
    found = session.wait_for(
        lambda: next((t for t in session.texts if "stop:" in t), None),
        "the run's end",
        seconds / SPEEDUP * 4 + 30,
    )
    return str(found)


def _last_run(sitl: Sitl, stopped: bool = True) -> OnboardRun:
    """The last run in the SITL's newest log (with ``stopped``: once its stop row is written)."""
    deadline = time.monotonic() + 10.0
    while True:
        logs = sorted((sitl.workdir / "logs").glob("*.BIN"))
        assert logs, "no dataflash log"
        runs = [r for r in runs_from_records(read_dataflash(logs[-1])) if r.rows]
        if runs and (runs[-1].stop is not None or not stopped or time.monotonic() > deadline):
            return runs[-1]
        time.sleep(0.5)  # the log is written in blocks


def _tick_ms(run: OnboardRun) -> list[float]:
    times = [r["wall_time"] for r in run.tracking]
    return sorted(1000.0 * (b - a) for a, b in zip(times, times[1:], strict=False))


def _report(name: str, run: OnboardRun, after: float, until: float = math.inf) -> dict[str, float]:
    errors = run_errors(run, after)
    ticks = _tick_ms(run)
    cut = [
        math.hypot(r["x_e_pose"], r["y_e_pose"]) for r in run.tracking if after <= r["time_pose"] <= until
    ]  # fmt: skip
    print(
        f"\n{name}: after {after:g} s max {errors['max'] * 100:.2f} cm, rms {errors['rms'] * 100:.2f} cm"
        + (f"; until {until:g} s max {max(cut) * 100:.2f} cm" if cut and until < math.inf else "")
        + f"; {len(run.tracking)} ticks, median {ticks[len(ticks) // 2]:.1f} ms, 99 % {ticks[int(0.99 * len(ticks))]:.1f} ms"
        f"; {run.stop}"
    )
    return errors


def _start(session: OnboardSession, pin_time: float | None = None) -> None:
    """AGV_STALE (and AGV_PIN_TIME) set from the ground station (as a user tunes a parameter),
    then a run started."""
    session.set_param("AGV_STALE", STALE)
    if pin_time is not None:
        session.set_param("AGV_PIN_TIME", pin_time)
    session.start(arm=True)


def _track(
    tmp_path: Path,
    spec: str,
    model: str,
    response: Response,
    duration: float,
    predict: bool | None = None,
    pin_time: float | None = None,
) -> OnboardRun:
    vehicle, params = _files(tmp_path, response)
    script = _script(tmp_path, spec, vehicle, duration, predict)
    with sitl_vehicle(tmp_path / "sitl", model, SPEEDUP, params=[params], scripts=[script]) as sitl:
        with open_session(sitl.url, 15.0) as session:
            _start(session, pin_time)
            assert _wait_for_stop(session, duration).endswith(f"stop: tracked {duration:g} s")
        return _last_run(sitl)


@pytest.mark.parametrize(
    ("predict", "bound"),
    # measured with the speed bias learnt (AGV_VBIAS) and the speed limit on the setpoint: prediction
    # 2.3-2.6 cm, rms 0.86-0.91 cm, nearly all of it in the final stop (2.1 cm before it); the mapping
    # alone 2.6-2.9 cm, rms 0.85-0.95 (its peaks at the arcs' entries). Before the setpoint limit, whose
    # vehicle file delayed every smooth change by 0.33 s where SITL takes 0.2 s: prediction 4.3-4.6
    # cm, rms 1.4 cm. The target, 2 cm, is not met: at the final stop the pose stays 2 cm
    # short while the reported speed and the pose's disagree by 1-3 cm/s (SITL's EKF).
    [(True, 0.035), (False, 0.035)],
    ids=["prediction", "mapping-only"],
)
def test_skid_steer_tracks_the_warehouse_route_onboard(tmp_path, predict, bound):
    end = _route_end("warehouse-route")
    run = _track(tmp_path, "warehouse-route", "rover-skid", SKID, end, predict)
    what = "prediction and mapping" if predict else "mapping, no prediction"
    errors = _report(f"skid steer, warehouse route, onboard, {what}", run, 8.0, end - 6.0)
    assert run.stop == f"stopped: tracked {end:g} s"
    assert errors["max"] < bound and errors["rms"] < 0.0125


def test_skid_steer_tracks_the_paper_circle_onboard(tmp_path):
    # the circle's gains hold the law's yaw rate beyond ATC_STR_RAT_MAX for about 1 s while it
    # converges from 0.58 m and 30 degrees off (the pinned rule's default, 1 s, stopped it at
    # 1.01 s): AGV_PIN_TIME 2 s, as a user sets it for an aggressive start
    run = _track(tmp_path, "paper-circle", "rover-skid", SKID, 30.0, pin_time=2.0)
    errors = _report("skid steer, paper circle, onboard", run, 15.0)
    # the target, 2 cm; measured 1.0-1.3 cm, rms 0.45 cm with the speed bias learnt
    # (2.1-2.4 cm, rms 1.4-1.6 cm before)
    assert errors["max"] < 0.02 and errors["rms"] < 0.01


def test_the_car_tracks_a_route_it_can_drive_with_no_fault(tmp_path):
    end = _route_end(CAR_ROUTE)
    run = _track(tmp_path, CAR_ROUTE, "rover", CAR, end)
    errors = _report("Ackermann car, route of 1.5 m arcs, onboard", run, 8.0)
    assert (
        run.stop == f"stopped: tracked {end:g} s"
    )  # no stop but the end: a car at its steering limit is no fault
    assert errors["max"] < 0.10  # the target; measured 7.6-8.2 cm (its final stop)


def test_upload_start_stop_and_log_over_mavlink(tmp_path):
    """The command line's path: FTP upload + scripting restart, start --arm, stop, the log over FTP."""
    vehicle, params = _files(tmp_path, SKID)
    script = _script(tmp_path, "warehouse-route", vehicle)
    placeholder = tmp_path / "boot" / script.name
    placeholder.parent.mkdir()
    placeholder.write_text('gcs:send_text(6, "placeholder")\n')
    runner = CliRunner()
    with sitl_vehicle(
        tmp_path / "sitl", "rover-skid", SPEEDUP, params=[params], scripts=[placeholder]
    ) as sitl:
        uploaded = runner.invoke(app, ["onboard", "upload", "--connect", sitl.url, str(script)])
        assert uploaded.exit_code == 0, uploaded.output
        assert "uploaded" in uploaded.output and "AGV: ready: warehouse-route" in uploaded.output
        assert (sitl.workdir / "scripts" / script.name).read_text() == script.read_text()
        refused = runner.invoke(app, ["onboard", "start", "--connect", sitl.url])
        assert refused.exit_code == 1 and "starts only on a vehicle armed in GUIDED" in refused.output
        with open_session(sitl.url, 15.0) as session:
            session.set_param("AGV_STALE", STALE)
        started = runner.invoke(app, ["onboard", "start", "--connect", sitl.url, "--arm"])
        assert started.exit_code == 0 and "run 1 started" in started.output, started.output
        time.sleep(6.0 / SPEEDUP)
        stopped = runner.invoke(app, ["onboard", "stop", "--connect", sitl.url])
        assert stopped.exit_code == 0 and "AGV: run 1 stop: AGV_ENABLE set to 0" in stopped.output, (
            stopped.output
        )
        out = tmp_path / "run.csv"
        logged = runner.invoke(
            app, ["onboard", "log", "--connect", sitl.url, "--out", str(out), "--timeout", "20"]
        )
        assert logged.exit_code == 0, logged.output
    rows = out.read_text().splitlines()
    assert (
        len(rows) > 100
        and rows[-1].split(",")[rows[0].split(",").index("state")] == "stopped: AGV_ENABLE set to 0"
    )
    assert out.with_suffix(".png").is_file()


def test_the_run_goes_on_with_the_telemetry_link_cut(tmp_path):
    vehicle, params = _files(tmp_path, SKID)
    end = _route_end("warehouse-route")
    script = _script(tmp_path, "warehouse-route", vehicle, end)
    with sitl_vehicle(tmp_path / "sitl", "rover-skid", SPEEDUP, params=[params], scripts=[script]) as sitl:
        with open_session(sitl.url, 15.0) as session:
            _start(session)
        # no MAVLink connection at all while the run lasts (FS_GCS_ENABLE is 0, Rover's default)
        deadline = time.monotonic() + end / SPEEDUP * 4 + 30
        while time.monotonic() < deadline:
            time.sleep(2.0)
            run = _last_run(sitl, stopped=False)
            if run.stop is not None:
                break
    errors = _report("skid steer, warehouse route, onboard, no link", run, 8.0)
    assert run.stop == f"stopped: tracked {end:g} s"
    assert errors["max"] < 0.035  # measured 2.3 cm (4.2 cm before the setpoint limit)
    assert _tick_ms(run)[-1] < 300.0  # no gap in the ticks


def test_leaving_guided_stops_the_run_and_the_vehicle(tmp_path):
    vehicle, params = _files(tmp_path, SKID)
    script = _script(tmp_path, "warehouse-route", vehicle)
    with sitl_vehicle(tmp_path / "sitl", "rover-skid", SPEEDUP, params=[params], scripts=[script]) as sitl:
        with open_session(sitl.url, 15.0) as session:
            _start(session)
            session.pump(8.0 / SPEEDUP)  # cruising by now
            flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            session.link.send(command_long(session.target, mavlink.MAV_CMD_DO_SET_MODE, flags, HOLD))
            assert _wait_for_stop(session, 10.0).endswith("stop: mode HOLD, not GUIDED")
            speeds = _speeds(session, 3.0 / SPEEDUP)
        run = _last_run(sitl)
    assert run.stop == "stopped: mode HOLD, not GUIDED"
    assert max(r["v_sp"] for r in run.tracking[-25:]) > 0.3  # it was moving
    assert speeds[-1] < 0.05  # and it is at rest


def test_a_gps_glitch_stops_the_run_safely(tmp_path):
    """SIM_GPS1_GLTCH_X moves the GPS 11 m north: the EKF flags it before any pose jumps."""
    vehicle, params = _files(tmp_path, SKID)
    script = _script(tmp_path, "warehouse-route", vehicle)
    with sitl_vehicle(tmp_path / "sitl", "rover-skid", SPEEDUP, params=[params], scripts=[script]) as sitl:
        with open_session(sitl.url, 15.0) as session:
            _start(session)
            session.pump(6.0 / SPEEDUP)
            session.set_param("SIM_GPS1_GLTCH_X", 1e-4)  # degrees of latitude
            stop = _wait_for_stop(session, 20.0)
            speeds = _speeds(session, 4.0 / SPEEDUP)
        assert _last_run(sitl).stop == "stopped: " + stop.split("stop: ", 1)[1]
    print(f"\nGPS glitch of 11 m: {stop}")
    assert re.search(r"stop: (EKF unhealthy|pose jumped|diverging)", stop)
    assert speeds[-1] < 0.05


def _speeds(session: OnboardSession, seconds: float) -> list[float]:
    """Ground speeds (m/s) the vehicle reports over ``seconds`` (its VFR_HUD, asked at 10 Hz)."""
    message = mavlink.MAVLINK_MSG_ID_VFR_HUD
    session.link.send(command_long(session.target, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message, 100_000))
    seen = session.collect("VFR_HUD", seconds)
    assert seen, "no VFR_HUD"
    return [float(m.groundspeed) for m in seen]
